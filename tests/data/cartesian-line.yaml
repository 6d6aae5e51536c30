# Point C on straight lines S -> G -> S (metres); joints from the elbow-up inverse kinematics.
format: 1
name: cartesian-line
description: straight-line pick and place of point C
space: cartesian
path: line
points:
  S: [0.45, -0.10, 0.30]
  G: [0.30, 0.30, 0.25]
start: S
cycle:
  - {hold_s: 1.0}
  - {move_to: G, duration_s: 4.0}
  - {hold_s: 1.0}
  - {move_to: S, duration_s: 4.0}
repeat: 2
load:
  - {from_s: 10.5, to_s: 15.5}
