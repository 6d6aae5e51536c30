# The MNN's learning-rate stability sweep of docs/controllers.md ("One rule for both learners"):
# F = 4 ... 40 on seeds 0-4, nominal.  The limit is the largest F that runs clean on every seed
# (the document found 25; 30 chatters on joints 2 and 3), and the shipped F = 8 is a third of it.
#   scorbotctl sweep config/sweeps/mnn-learning-rate.yaml --out /tmp/mnn-sweep
format: 1
description: MNN learning rate F, nominal, seeds 0-4 (docs/controllers.md, One rule for both learners)
scenario: paper
seeds: 0-4
base: {controller: mnn, realism: false}
grid:
  controllers.mnn.learning_rate_output: [4, 8, 12, 16, 20, 25, 30, 35, 40]
