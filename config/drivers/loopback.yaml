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
  # The simulated arm's own plant, apart from the controllers' model (controller/plants.py):
  # nominal = the controllers' model (the arm file's plant_variant, H2); h1 = paper-model.md 1.3's
  # H1 variant; rigid-body = controller/rigid_body.py, built from the DH lengths and link masses.
  plant:
    name: nominal
    rigid_body:                          # used by name: rigid-body (docs/plant-model.md)
      d1_m: 0.016                        # [EXTERNAL] shoulder offset (DH a1)
      l2_m: 0.221                        # [EXTERNAL] upper arm
      l3_m: 0.366                        # [EXTERNAL] forearm + locked wrist and gripper (221 + 145 mm)
      link2_mass_kg: 2.0                 # [GUESS] of the 11.5 kg arm
      link3_mass_kg: 1.2                 # [GUESS]
      link2_com_fraction: 0.5            # [GUESS]
      link3_com_fraction: 0.4            # [GUESS]
      payload_kg: 1.0                    # [EXTERNAL] the rated payload, a point mass at the tool
      drive_inertia_kg_m2: [0.030, 0.898, 0.373]   # [fitted] to H2 (bench/plant_seeds.py --fit)
      torque_per_u_n_m: [7.94, 36.5, 36.5]         # [fitted] N m per unit u
