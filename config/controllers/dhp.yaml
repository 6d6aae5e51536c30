# DHP tracking controller (paper-model.md sections 2-5), built with
# config.schema.build(controller.dhp.DHPConfig, ...).  Labels as in paper-model.md 0.1:
# [SEED] stated in the article, [INFERRED] reconstructed, [CALIBRATED] chosen with the reference
# simulation, [GUESS] a working placeholder.
gains:                       # the same for the PD, MNN and DHP systems ("the same set of parameters")
  lambda_: [1.0, 1.0, 1.0]   # [CALIBRATED] Lambda [1/s], s = e2 + Lambda e
  k_d: [1.2, 1.2, 1.2]       # [CALIBRATED] K_D in form (19): closed loop s(k+1) = (I - K_D) s(k) + ...
n_neurons: 8                 # [SEED] neurons of each of the 3 actor and 3 critic RVFL nets
input_weight_range: [-1.0, 1.0]   # [GUESS] fixed random input weights D in [low, high]
input_weight_draw: uniform   # [GUESS] uniform: D ~ U(low, high) i.i.d.; stratified: per net and input, the n
                             #   weights one in each of n equal strata of the range (Latin hypercube)
beta: 1.0                    # [GUESS] bipolar sigmoid S(v) = 2/(1+exp(-beta v)) - 1
kappa_actor: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]   # [GUESS] scaling of [1, s, e1, e2, q_d, q'_d, q, q']
kappa_critic: [1.0, 1.0]     # [GUESS] scaling of [1, s]
r: [1.0, 1.0, 1.0]           # [GUESS] R of the local cost L_C = 1/2 s^T R s
gamma: 0.5                   # [GUESS] discount factor
learning_rate_actor: [0.1, 0.1, 0.1]    # [CALIBRATED] Gamma_A: a third of the largest value clean on seeds 0-4
learning_rate_critic: [0.1, 0.1, 0.1]   # [CALIBRATED] Gamma_C   (0.3; 0.4 chatters on seeds 1, 4), as the MNN's F
k_actor: 0.001               # [GUESS] k_A of the regularisation -k_A Gamma_A W_A
k_critic: 0.001              # [GUESS] k_C of the regularisation -k_C Gamma_C W_C
l_max: 10                    # [GUESS] most internal-loop iterations per step
stop_actor_error: 1.0e-4     # [GUESS] the loop stops early once every |e_A| is below this ...
stop_critic_error: 1.0e-4    # [GUESS] ... and every |e_C| below this
supervisory:                 # u_S = I* (b + sigma) sgn(s), I*_jj = 1 iff |s_j| >= Phi [INFERRED form]
  phi: 0.5                   # [GUESS] boundary layer Phi [rad/s]
  sigma: 0.05                # [GUESS]
  b: [0.1, 0.1, 0.1]         # [GUESS] bound of |Y_f + u_A + Y_taud|
weight_bound: 100.0          # [GUESS] safety: an output-weight norm above this is divergence
