# The default controller on the panda preset with its joint limits on (kmfdq/sim/arm.py): 100 trials, a budget of 150 primitives.
# Starts and targets are drawn within the preset's joint ranges (enforced only with joint_limits: true);
# k and the initial exploration follow the joint count n (k = n + 1, 2·(n + 1) exploratory primitives)
# unless set below.
trials:
  budget: 150
arm:
  preset: panda
  joint_limits: true          # the published joint ranges enforced by MuJoCo (soft limits)
controller:
  memory: 256                 # ≥ initial_explore + budget + reexplore_max
  explore_scale: 0.05         # exploratory moves of median DQdist 0.10 (the paper arm: 0.085); 0.19 at 0.1 (docs/arms.md)
  k: 14                       # 2n neighbours: an averaged fit; with k = n + 1 = 8, 58 % against 60 % (docs/arms.md)
