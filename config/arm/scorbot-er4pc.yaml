# Scorbot-ER 4pc, three driven joints (1 base, 2 shoulder, 3 elbow); wrist and gripper locked.
# Sources: shared/design/scorbot-hardware.md and paper-model.md 1.6.  Angles in the paper's
# convention (q2 from the horizontal, q3 relative to link 2, elbow-up q3 < 0).
name: scorbot-er4pc
plant_variant: H2              # H2 (default) or H1: where p5 and p7 sit in M and G
geometry:
  l1_m: 0.349                  # shoulder pivot height above the base origin
  d1_m: 0.016                  # shoulder pivot offset from the base axis
  l2_m: 0.221                  # upper arm
  l3_m: 0.366                  # forearm + locked wrist and gripper (0.221 + 0.145)
limits:
  q_min_rad: [-2.60, -0.55, -2.20]     # soft limits, a few degrees inside the manual span
  q_max_rad: [2.60, 2.20, 2.20]
  hard_min_rad: [-2.7053, -0.6109, -2.2689]   # manual span: base 310 deg, shoulder -35/+130, elbow +-130
  hard_max_rad: [2.7053, 2.2689, 2.2689]
  v_max_rad_s: [1.0, 1.0, 1.0]
  a_max_rad_s2: [3.0, 3.0, 3.0]
  u_max: [1.0, 1.0, 1.0]               # normalised drive command saturation
  singular_margin_rad: 0.05
encoders:
  counts_per_rad: [8129.85, 6503.60, 6503.60]   # 141.89 / 113.51 / 113.51 counts per degree
  direction: [-1, -1, 1]
homing:
  order: [2, 3, 1]                     # shoulder, elbow, base (the manual's order)
  switch_edge_rad: [0.0, 1.0, -1.2]    # where each home switch opens: the joint's reference
  switch_width_rad: [0.03, 0.03, 0.03]
  search_direction: [1, 1, -1]
  search_speed_rad_s: [0.15, 0.15, 0.15]
  backoff_speed_rad_s: [0.02, 0.02, 0.02]
  max_search_rad: [5.5, 2.8, 4.4]
  timeout_s: 90.0
  ready_pose_rad: [0.0, 0.4, -0.9]     # the scenario's start S
