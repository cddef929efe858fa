# The default controller on the ur5e preset with its joint limits on (kmfdq/sim/arm.py): 100 trials, a
# budget of 150 primitives; otherwise configs/arms/ur5e.yaml.
trials:
  budget: 150
arm:
  preset: ur5e
  joint_limits: true          # the published joint ranges enforced by MuJoCo (soft limits)
