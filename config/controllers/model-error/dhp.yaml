# DHP for an arm whose dynamics are not the model (docs/controllers.md, "The model-error profile").
# Only the keys that differ from ../dhp.yaml are here; every other key is the shipped default.
# Not the article's settings: the article's scenario and Table 1 comparison use ../dhp.yaml.
gains:
  k_d: [1.0, 1.0, 1.0]       # the PD base s(k+1) = (I - K_D M^-1 M^) s stays stable while the model
                             #   overestimates the inertia by up to 2/K_D = 2x (1.67x at the article's 1.2;
                             #   the rigid-body arm needs 1.73x)
n_neurons: 16                # twice the article's 8: more sigmoids average the random input draw out
learning_rate_actor: [0.05, 0.05, 0.05]    # halved with the neurons doubled, so that n x Gamma (the
learning_rate_critic: [0.05, 0.05, 0.05]   #   actor's gain) stays the shipped 8 x 0.1 = 0.8
