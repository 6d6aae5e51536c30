# Far is 0.98 m from the shoulder pivot; the arm reaches 0.587 m.
format: 1
name: bad-unreachable
space: cartesian
points: {S: [0.541, 0.0, 0.260], Far: [1.0, 0.0, 0.349]}
start: S
cycle:
  - {move_to: Far, duration_s: 5.0}
