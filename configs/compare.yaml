# Every registered built-in controller (kmfdq, broyden, kmf_linear, model_based) on the default study's
# trials (configs/robustness.yaml): the same starts, targets and keys for each.
#   kmfdq compare configs/compare.yaml --out runs/compare
trials:
  start_low_deg: [-180, -150, -150]
  start_high_deg: [180, 150, 150]
  target_low_deg: [-180, -150, -150]
  target_high_deg: [180, 150, 150]
