# A hold takes hold_s; duration_s belongs to moves.
format: 1
name: bad-hold-with-duration
points: {S: [0.0, 0.4, -0.9]}
start: S
cycle:
  - {hold_s: 2.0, duration_s: 2.0}
