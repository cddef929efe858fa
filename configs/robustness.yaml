# The paper's robustness study (Section 5): 100 random trials, a budget of 100 primitives, the 3-DOF arm
# of Table 1 (the paper3 preset). Only what differs from the defaults is written here; every key, its
# default and its meaning: docs/configuration.md.
#   kmfdq run configs/robustness.yaml --out runs/robustness
trials:
  start_low_deg: [-180, -150, -150]     # starts and targets uniform per joint in these bounds
  start_high_deg: [180, 150, 150]
  target_low_deg: [-180, -150, -150]
  target_high_deg: [180, 150, 150]
