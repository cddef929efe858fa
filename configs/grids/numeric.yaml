# Twelve cells over settings the compiled programs take as traced values (config.TRACED): σ, the
# surprise rule and the exploration torques, on the default study (configs/robustness.yaml's settings, as below).
# All twelve run as one rollout of one compiled program (1,200 trials side by side in the lanes):
#   kmfdq run configs/grids/numeric.yaml --out runs/grids/numeric
# experiments/bench_grid.py times it against the twelve cells run as twelve commands.
grid:
  axes:
    task.sigma:               [0.01, 0.02]
    controller.surprise_ratio: [1.0, 2.0, 4.0]
    controller.explore_scale:  [0.05, 0.1]
trials:
  start_low_deg: [-180, -150, -150]
  start_high_deg: [180, 150, 150]
  target_low_deg: [-180, -150, -150]
  target_high_deg: [180, 150, 150]
