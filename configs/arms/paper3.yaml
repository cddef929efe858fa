# The default controller on the paper3 preset (kmfdq/sim/arm.py): 100 trials, a budget of 150 primitives.
# Starts and targets are drawn within the preset's joint ranges (enforced only with joint_limits: true);
# k and the initial exploration follow the joint count n (k = n + 1, 2·(n + 1) exploratory primitives).
trials:
  budget: 150
controller:
  memory: 256                 # ≥ initial_explore + budget + reexplore_max
