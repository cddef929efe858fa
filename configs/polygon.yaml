# The polygon experiment (Section 5, Table 2, Figs. 3-6): from the start pose, reach four target
# poses in order, keeping the controller's memory between targets (the paper3 preset).
#   kmfdq polygon configs/polygon.yaml --out runs/polygon
start_deg: [125, 0, -15]        # joint angles: the harness places the arm, the controller never sees them
budget: 100                     # primitives per target
targets:                        # Table 2: position (m), orientation as Euler XYZ (rad)
  - {position: [-0.6827, 0.9525, 0.3565], euler_xyz: [-1.5710, 1.3350, -2.3476]}
  - {position: [-0.1410, 1.1470, 0.3830], euler_xyz: [1.5706, 1.3089, 0.8729]}
  - {position: [0.1216, 1.4198, 0.1710], euler_xyz: [1.5709, 1.3090, 0.3489]}
  - {position: [-0.8506, 1.2148, -0.1294], euler_xyz: [-1.5709, 0.9599, 2.8797]}
