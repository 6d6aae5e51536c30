# The trajectory lasts 7.5 s; the load interval ends at 9 s.
format: 1
name: bad-load-past-end
points: {S: [0.0, 0.4, -0.9], G: [1.2, 0.8, -1.5]}
start: S
cycle:
  - {hold_s: 2.5}
  - {move_to: G, duration_s: 5.0}
load:
  - {from_s: 1.0, to_s: 9.0}
