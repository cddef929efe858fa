# The default controller on the panda preset with its joint limits on (kmfdq/sim/arm.py): 100 trials, a
# budget of 150 primitives; otherwise configs/arms/panda.yaml.
trials:
  budget: 150
arm:
  preset: panda
  joint_limits: true          # the published joint ranges enforced by MuJoCo (soft limits)
