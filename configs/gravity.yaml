# Model-free reaching under gravity: the paper's study with gravity on, a 150-primitive
# budget and the learned holding torque (docs/gravity.md). Joint 3 of the paper
# arm carries the load; joints 1 and 2 turn about vertical axes.
trials:
  budget: 150                 # primitives (square waves), exploration included; the looks ride on each
  start_low_deg: [-180, -150, -150]
  start_high_deg: [180, 150, 150]
  target_low_deg: [-180, -150, -150]
  target_high_deg: [180, 150, 150]
arm:
  gravity: true
controller:
  initial_explore: 4          # n + 1 exploratory primitives, not 2·(n + 1)
  memory: 256                 # room for every primitive of a trial
  holding: learned            # after every primitive a look phase at the hold, and one per probed joint at +probe·limit
