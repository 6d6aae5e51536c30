# The daemon's own law for holding, braking, homing and the approach to a trajectory's start
# (controller/hold.py): the PD law plus the model's C, F, G at the reference velocity, plus a
# bounded integrator for the part of gravity the model gets wrong.
# Not one of the article's controllers, so its gains are not the article's: K_D = 0.6 keeps the
# discrete loop stable with a whole period of extra delay (a late cycle), where 1.2 is not.
gains:
  lambda_: [2.0, 2.0, 2.0]   # [1/s]
  k_d: [0.6, 0.6, 0.6]       # [-], stable for 0 < K_D < 1 even with one period of delay
integral:
  # U_I(k+1) = clip(U_I(k) - h M^(q) K_I s(k), +-limit_u), only on joints with |e| < zone_rad.
  # Reset on every enable, frozen while braking, handed over when tracking begins.
  k_i: [600.0, 600.0, 600.0]     # [1/s^2]: closed-loop poles -44, -14, -2.0 1/s (0 switches it off)
  limit_u: [0.15, 0.15, 0.15]    # [-] windup bound: the largest gravity error it may correct
  zone_rad: [0.05, 0.05, 0.05]   # [rad] conditional integration: no windup while far off
handover:
  # The tracking controller's first command continues the hold law's last one through an offset
  # outside its networks, decaying with this time constant (controller/handover.py).
  decay_s: 0.5                   # [s]
