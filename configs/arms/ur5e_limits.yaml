# The default controller on the ur5e preset with its joint limits on (kmfdq/sim/arm.py): 100 trials, a budget of 150 primitives.
# Starts and targets are drawn within the preset's joint ranges (enforced only with joint_limits: true);
# k and the initial exploration follow the joint count n (k = n + 1, 2·(n + 1) exploratory primitives)
# unless set below.
trials:
  budget: 150
arm:
  preset: ur5e
  joint_limits: true          # the published joint ranges enforced by MuJoCo (soft limits)
controller:
  memory: 256                 # ≥ initial_explore + budget + reexplore_max
  explore_scale: 0.03         # an exploratory primitive then moves the end effector about as far as the
                              # paper arm's do (DQdist ≈ 0.09); at 0.1 they moved 0.30 (docs/arms.md)
  step_cap: 0.05              # sub-goals half as far as the default 0.1: 80 % against 71 % at 0.1 (docs/arms.md)
