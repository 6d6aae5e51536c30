# move_to names a point that is not defined.
format: 1
name: bad-unknown-point
points: {S: [0.0, 0.4, -0.9], G: [1.2, 0.8, -1.5]}
start: S
cycle:
  - {move_to: G, duration_s: 5.0}
  - {move_to: H, duration_s: 5.0}
