# MNN comparison controller (paper-model.md section 6): Lewis-type two-layer NN with
# e-modification on the PD base, built with config.schema.build(controller.mnn.MNNConfig, ...).
# The article's [13] gives no numbers: [GUESS] values are paper-model.md's placeholders,
# [CALIBRATED] ones were tuned on the offline scenario (docs/controllers.md).
gains:                       # the same for the PD, MNN and DHP systems ("the same set of parameters")
  lambda_: [1.0, 1.0, 1.0]   # [CALIBRATED] Lambda [1/s], s = e2 + Lambda e
  k_d: [1.2, 1.2, 1.2]       # [CALIBRATED] K_D in form (19)
n_hidden: 10                 # [GUESS] hidden sigmoid neurons
hidden_weight_range: [-0.5, 0.5]   # [GUESS] initial hidden weights V ~ U(low, high); W starts at 0
input_scale: [1.0, 1.0, 1.0, 1.0, 1.0]   # [GUESS] scaling of e_d, e_d', q_d, q_d', q_d''
learning_rate_output: 8.0    # [CALIBRATED] F: a third of the largest value clean on seeds 0-4 (25; 30 chatters)
learning_rate_hidden: 1.0    # [GUESS] G (0 to 10 changed the indices by < 5 %)
e_modification: 0.01         # [GUESS] kappa
robust_gain: 0.0             # [GUESS] K_Z: robust term omitted, as in many lab implementations
robust_bound: 0.0            # [GUESS] Z_B
weight_bound: 1000.0         # [GUESS] safety: a weight norm above this is divergence
