# Twelve cells over settings the compiled programs take as traced values (config.TRACED): σ, the
# surprise rule and the exploration torques, on the default study (configs/robustness.yaml, copied below).
# All twelve run as one rollout of one compiled program (1,200 trials side by side in the lanes):
#   python experiments/robustness.py --config configs/grids/numeric.yaml --out runs/grids/numeric
# experiments/bench_grid.py times it against the twelve cells run as twelve commands.
grid:
  axes:
    controller.sigma:          [0.01, 0.02]
    controller.surprise_ratio: [1.0, 2.0, 4.0]
    controller.explore_scale:  [0.05, 0.1]
seed: 0
trials:
  n: 100
  budget: 100                 # primitives; success_rate counts exploration too
  start_low_deg: [-180, -150, -150]
  start_high_deg: [180, 150, 150]
  target_low_deg: [-180, -150, -150]
  target_high_deg: [180, 150, 150]
  target_offset_deg: null     # null: targets independent of starts; a number: start ± offset per joint
arm:
  preset: paper3              # the paper's 3-DOF arm (Table 1); presets and DH tables: kmfdq/robot.py
  link_masses: [1.0, 1.0, 1.0]
  damping: 0.05
  torque_limit: 10.0          # |b_j| ≤ 10 N·m
  gravity: false
  timestep: 0.002
  link_length_spread: 0.0     # per-trial relative spread; the controller is never told
  link_mass_spread: 0.0
primitive:
  duration: 0.3               # square wave d_p (eq. 18)
  brake: 0.1                  # settling: joint damping raised for this long, no joint sensing
  brake_damping: 50.0
controller:
  k: 4
  sigma: 0.01                 # termination accuracy on DQdist
  step_cap: 0.1                # ScLERP sub-goal at most this DQdist away (the sequential reference used 0.05)
  final_cap: 0.03              # the last step starts at most this far from the target (beyond the paper)
  memory: 160
  initial_explore: 8
  explore_scale: 0.1          # exploratory torques uniform in ±0.1·limit (±1 N·m)
  reexplore_count: 2
  reexplore_max: 40
  surprise_ratio: 2.0         # re-explore when dist(anticipated, achieved) > ratio·|anticipated| (reference: 0.5)
  surprise_min: 0.005         # ... and > this
  regression:
    max_iter: 100
    tol: null                 # null: 4·eps of the dtype (the objective's round-off level)
run:
  chunk: 10                   # primitives per jitted chunk; finished trials are packed out between chunks
  lanes: 16                   # trials each device steps together (on a GPU: thousands)
