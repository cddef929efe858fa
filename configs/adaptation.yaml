# Adaptation (the paper's Section 4 claim, tested): the default study's arm and controller, a 150-primitive
# budget, and each scenario below run as a study of 100 trials for every controller on identical trials.
# `python experiments/adaptation.py --config configs/adaptation.yaml --out DIR`. An event changes every
# trial's arm at a primitive (0-based, exploration counted) without telling the controller; targets are
# reachable by the arm as it is after its last event. Keys: kmfdq/config.py (Event, ObservationConfig).
seed: 0
trials:
  n: 100
  budget: 150                 # primitives; success_rate counts exploration too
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
  memory: 200
  initial_explore: 8
  explore_scale: 0.1          # exploratory torques uniform in ±0.1·limit (±1 N·m)
  reexplore_count: 2
  reexplore_max: 40
  surprise_ratio: 2.0         # re-explore when dist(anticipated, achieved) > ratio·|anticipated| (reference: 0.5)
  surprise_min: 0.005         # ... and > this
  forget: surprise            # after a surprise, older entries are neighbours only when too few newer ones exist (none: never; README)
  regression:
    max_iter: 100
    tol: null                 # null: 4·eps of the dtype (the objective's round-off level)
run:
  chunk: 10                   # primitives per jitted chunk; finished trials are packed out between chunks
  lanes: 16                   # trials each device steps together (on a GPU: thousands)
controllers: [kmfdq, broyden, kmf_linear, model_based]
scenarios:
  - name: none
  - name: link3_x2                # link 3 twice as long (Kormushev et al. 2015: a 100 % elongation)
    events: [{at: 15, link_scale: [1.0, 1.0, 2.0]}]
  - name: tool_0.2m               # a 0.2 m rigid extension of the end effector along link 3
    events: [{at: 15, tool: [0.2, 0.0, 0.0]}]
  - name: joint2_35deg            # joint 2 bent by 35° (its zero moves)
    events: [{at: 15, joint_offset_deg: [0.0, 35.0, 0.0]}]
  - name: camera                  # a noisy camera on every pose the controllers see; judged on the true pose
    observation: {noise_position_mm: 1.0, noise_orientation_deg: 0.5}
    set: [controller.confirm=2]   # hold after a second look within σ (README: why, and what 1 and 3 give)
