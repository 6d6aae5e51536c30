# The daemon's own law for holding, braking, homing and the approach to a trajectory's start
# (controller/hold.py): the PD law plus the model's C, F, G at the reference velocity.
# Not one of the article's controllers, so its gains are not the article's: K_D = 0.6 keeps the
# discrete loop stable with a whole period of extra delay (a late cycle), where 1.2 is not.
gains:
  lambda_: [2.0, 2.0, 2.0]   # [1/s]
  k_d: [0.6, 0.6, 0.6]       # [-], stable for 0 < K_D < 1 even with one period of delay
