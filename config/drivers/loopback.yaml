# Options of the loopback driver (drivers/loopback.py, LoopbackOptions): the driver contract over
# the in-process simulated arm (drivers/sim_arm.py).  No hardware, no root.  Every key is
# optional; an unknown key is an error naming it.  The plant variant comes from the arm config.
report_velocity: false        # true: ideal velocity sensor (Feedback.qd_rad_s from the plant)
actuator_delay_cycles: 0      # commands take effect this many writes later
sim:
  initial_q_rad: [-0.3, 0.2, -0.6]   # park pose: before each home switch in its search direction
  absolute_encoders: false           # true: counts in the paper's frame, no homing needed
  substeps: 10                       # RK4 steps per 10 ms
  max_step_s: 0.002                  # longest RK4 step
  noise_counts: 0.0                  # std of Gaussian count noise
  seed: 0
  switch_offset_rad: [0.0, 0.0, 0.0] # mis-placed home switches
  watchdog_timeout_s: 0.05           # device watchdog (the box's default 50 ms)
  overcurrent_u: 0.6                 # |u| above this on a stalled joint ...
  overcurrent_after_s: 0.3           # ... for this long latches "overcurrent"
