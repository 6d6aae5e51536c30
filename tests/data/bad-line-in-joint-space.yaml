# path: line is a straight line of point C: it needs space: cartesian.
format: 1
name: bad-line-in-joint-space
path: line
points: {S: [0.0, 0.4, -0.9], G: [1.2, 0.8, -1.5]}
start: S
cycle:
  - {move_to: G, duration_s: 5.0}
