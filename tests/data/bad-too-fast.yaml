# 2 rad of base rotation in 2.5 s peaks at 1.5 rad/s (limit 1.0) while the acceleration stays
# at 1.85 rad/s^2 (limit 3.0): the velocity limit is what breaks.
format: 1
name: bad-too-fast
points: {A: [-1.0, 0.4, -0.9], B: [1.0, 0.4, -0.9]}
start: A
cycle:
  - {hold_s: 0.5}
  - {move_to: B, duration_s: 2.5}
