# The settings table of docs/studies.md as one grid: the default study (configs/robustness.yaml's settings, as below)
# with the sub-goal cap, the surprise rule and the last short step swept together (mode zip: the
# i-th value of each axis makes cell i). Run it with
#   kmfdq run configs/grids/settings.yaml --out runs/grids/settings
grid:
  mode: zip
  axes:
    #                         reference  cap 0.05,  cap 0.1,   cap 0.1,   the default
    #                                    no re-ex.  no re-ex.  ratio 2
    controller.step_cap:       [0.05,     0.05,      0.1,       0.1,       0.1]
    controller.surprise_ratio: [0.5,      2.0,       2.0,       2.0,       2.0]
    controller.reexplore_max:  [40,       0,         0,         40,        40]
    controller.final_cap:      [0.0,      0.0,       0.0,       0.0,       0.03]
trials:
  start_low_deg: [-180, -150, -150]
  start_high_deg: [180, 150, 150]
  target_low_deg: [-180, -150, -150]
  target_high_deg: [180, 150, 150]
controller:
  memory: 160                 # one memory size for every cell (with reexplore_max 0 the derived one is 128)
