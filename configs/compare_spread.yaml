# The comparison on arms the controllers were not told about: each trial's link lengths ×(1 ± 0.3);
# model_based keeps the nominal lengths.
#   kmfdq compare configs/compare_spread.yaml --out runs/compare_spread
trials:
  start_low_deg: [-180, -150, -150]
  start_high_deg: [180, 150, 150]
  target_low_deg: [-180, -150, -150]
  target_high_deg: [180, 150, 150]
arm:
  link_length_spread: 0.3
