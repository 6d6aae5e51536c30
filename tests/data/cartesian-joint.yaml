# The same Cartesian points, but the moves interpolate the joints (C then follows a curve).
format: 1
name: cartesian-joint
space: cartesian
path: joint
points:
  S: [0.45, -0.10, 0.30]
  G: [0.30, 0.30, 0.25]
start: S
cycle:
  - {move_to: G, duration_s: 4.0}
  - {move_to: S, duration_s: 4.0}
