# DHP's learning-rate stability sweep of docs/controllers.md: Gamma_A = Gamma_C = 0.05 ... 0.8 on
# seeds 0-4, nominal (clean up to 0.3; 0.4 chatters on joint 1 for seeds 1 and 4; shipped 0.1).
# The two rates move together, so each value is one entry of `points` (a grid would cross them).
#   scorbotctl sweep config/sweeps/dhp-learning-rate.yaml --out /tmp/dhp-sweep
format: 1
description: DHP learning rates Gamma_A = Gamma_C, nominal, seeds 0-4 (docs/controllers.md)
scenario: paper
seeds: 0-4
base: {controller: dhp, realism: false}
points:
  - {controllers.dhp.learning_rate_actor: [0.05, 0.05, 0.05], controllers.dhp.learning_rate_critic: [0.05, 0.05, 0.05]}
  - {controllers.dhp.learning_rate_actor: [0.1, 0.1, 0.1], controllers.dhp.learning_rate_critic: [0.1, 0.1, 0.1]}
  - {controllers.dhp.learning_rate_actor: [0.2, 0.2, 0.2], controllers.dhp.learning_rate_critic: [0.2, 0.2, 0.2]}
  - {controllers.dhp.learning_rate_actor: [0.3, 0.3, 0.3], controllers.dhp.learning_rate_critic: [0.3, 0.3, 0.3]}
  - {controllers.dhp.learning_rate_actor: [0.4, 0.4, 0.4], controllers.dhp.learning_rate_critic: [0.4, 0.4, 0.4]}
  - {controllers.dhp.learning_rate_actor: [0.5, 0.5, 0.5], controllers.dhp.learning_rate_critic: [0.5, 0.5, 0.5]}
  - {controllers.dhp.learning_rate_actor: [0.8, 0.8, 0.8], controllers.dhp.learning_rate_critic: [0.8, 0.8, 0.8]}
