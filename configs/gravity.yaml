# Model-free reaching under gravity (issue 13): the paper's study with gravity on, a 150-primitive
# budget and the learned holding torque (kmfdq/controller.py, README "Gravity"). Joint 3 of the paper
# arm carries the load; joints 1 and 2 turn about vertical axes.
seed: 0
trials:
  n: 100
  budget: 150                 # primitives (square waves), exploration included; the looks ride on each
  start_low_deg: [-180, -150, -150]
  start_high_deg: [180, 150, 150]
  target_low_deg: [-180, -150, -150]
  target_high_deg: [180, 150, 150]
arm:
  preset: paper3
  gravity: true
primitive:
  duration: 0.3
  brake: 0.1
  brake_damping: 50.0
controller:
  k: 4
  initial_explore: 4          # n + 1 exploratory primitives, not 2·(n + 1)
  memory: 256                 # room for every primitive of a trial
  holding: learned            # after every primitive a look phase at the hold, and one per probed joint at +probe·limit
  probe: 0.1
run:
  chunk: 10
  lanes: 16
