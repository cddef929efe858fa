# Model-free reaching under gravity on the Panda: configs/arms/panda.yaml with gravity on,
# the learned holding torque and a budget of 200 primitives. The brake and the waves are the UR5e's
# (configs/gravity_ur5e.yaml): a stiff brake for linear look phases, waves of a third of the duration
# (the exploration sizes itself to them). Its seven joints leave the looks a self-motion they cannot see at
# one brake; the controller adds a look phase with the brake scaled per joint (docs/gravity.md).
trials:
  budget: 200
arm:
  preset: panda
  gravity: true
primitive:
  duration: 0.1               # s of square wave (the default 0.3)
  brake_damping: 500.0        # N·m·s/rad
controller:
  holding: learned            # after every primitive a look phase at the hold, one per probed joint, one at a scaled brake
