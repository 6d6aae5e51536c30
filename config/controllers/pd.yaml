# PD-only baseline (paper-model.md 4.2): u = -(1/h) M^ [K_D s - Y_D], Y_D = h (q''_d - Lambda e2).
# Built with config.schema.build(controller.pd.PDConfig, ...).  The gains are the same for the
# PD, MNN and DHP systems (the article: "the same set of parameters"): keep the three files equal.
gains:
  lambda_: [1.0, 1.0, 1.0]   # [CALIBRATED] Lambda [1/s], s = e2 + Lambda e
  k_d: [1.2, 1.2, 1.2]       # [CALIBRATED] K_D in form (19): closed loop s(k+1) = (I - K_D) s(k) + ...
