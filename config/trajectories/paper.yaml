# The article's pick-and-place scenario (Szuster & Gierlak 2016; paper-model.md 5.1).
# Structure [SEED]: three cycles S -> G -> S of point C, cycle 1 ends at 15 s, the load is
# carried from S to G in cycles 2 and 3.  Times and points [INFERRED/GUESS]: edit freely;
# every sample is validated against the arm's limits before anything moves.
format: 1
name: paper
description: Pick-and-place S -> G -> S, three 15 s cycles, load carried S -> G in cycles 2 and 3
space: joint            # points are joint angles [rad]: base, shoulder, elbow
path: joint             # quintic rest-to-rest moves in joint space
points:
  S: [0.0, 0.4, -0.9]   # C = (0.541, 0.000, 0.260) m
  G: [1.2, 0.8, -1.5]   # C = (0.163, 0.419, 0.272) m
start: S
cycle:
  - {hold_s: 2.5}                    # S-dwell (the load is picked here in cycles 2, 3)
  - {move_to: G, duration_s: 5.0}
  - {hold_s: 2.5}                    # G-dwell (the load is released here)
  - {move_to: S, duration_s: 5.0}
repeat: 3
load:                                # dp = 1: the plant switches to the load parameters
  - {from_s: 16.25, to_s: 23.75}
  - {from_s: 31.25, to_s: 38.75}
