# The default controller on the planar2 preset (kmfdq/sim/arm.py): 100 trials, a budget of 150 primitives.
# Starts and targets are drawn within the preset's joint ranges (enforced only with joint_limits: true);
# the controller's settings follow the arm (k = n + 1, 2·(n + 1) exploratory primitives, the exploration
# sized to its moves): none are tuned here.
trials:
  budget: 150
arm:
  preset: planar2
