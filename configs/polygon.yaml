# The polygon experiment (Section 5, Table 2, Figs. 3-6): from the start pose, reach four target
# poses in order, keeping the controller's memory between targets.
seed: 0
start_deg: [125, 0, -15]        # joint angles: the harness places the arm, the controller never sees them
budget: 100                     # primitives per target
targets:                        # Table 2: position (m), orientation as Euler XYZ (rad)
  - {position: [-0.6827, 0.9525, 0.3565], euler_xyz: [-1.5710, 1.3350, -2.3476]}
  - {position: [-0.1410, 1.1470, 0.3830], euler_xyz: [1.5706, 1.3089, 0.8729]}
  - {position: [0.1216, 1.4198, 0.1710], euler_xyz: [1.5709, 1.3090, 0.3489]}
  - {position: [-0.8506, 1.2148, -0.1294], euler_xyz: [-1.5709, 0.9599, 2.8797]}
arm:
  preset: paper3              # the paper's 3-DOF arm (Table 1); presets and DH tables: kmfdq/robot.py
  link_masses: [1.0, 1.0, 1.0]
  damping: 0.05
  torque_limit: 10.0
  gravity: false
  timestep: 0.002
primitive:
  duration: 0.3
  brake: 0.1
  brake_damping: 50.0
controller:
  k: 4
  sigma: 0.01
  step_cap: 0.1
  final_cap: 0.03              # the last step starts at most this far from the target (beyond the paper)
  memory: 576                   # ≥ initial_explore + 4·(budget + reexplore_max)
  initial_explore: 8
  explore_scale: 0.1          # exploratory torques uniform in ±0.1·limit (±1 N·m)
  reexplore_count: 2
  reexplore_max: 40
  surprise_ratio: 2.0
  surprise_min: 0.005
