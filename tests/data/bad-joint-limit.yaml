# G turns the base to 2.9 rad, beyond its soft limit of 2.6 rad.
format: 1
name: bad-joint-limit
points: {S: [0.0, 0.4, -0.9], G: [2.9, 0.4, -0.9]}
start: S
cycle:
  - {hold_s: 1.0}
  - {move_to: G, duration_s: 8.0}
