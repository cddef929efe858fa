# Model-free reaching under gravity on the UR5e: configs/arms/ur5e.yaml with gravity on, the
# learned holding torque and a budget of 200 primitives. Its shoulder carries up to 57 N·m, so the
# look phases need a stiffer brake than the paper arm's, and the primitives are a third as long and
# the exploration, sized to its moves, nine times as strong: a hold error then moves the arm a ninth as much
# against a wave's motion (docs/gravity.md).
trials:
  budget: 200
arm:
  preset: ur5e
  gravity: true
primitive:
  duration: 0.1               # s of square wave (the default 0.3)
  brake_damping: 500.0        # N·m·s/rad: at 50 the shoulder's lag, I/c, is most of a 0.1 s look phase
controller:
  holding: learned            # after every primitive a look phase at the hold, and one per probed joint at +probe·limit
