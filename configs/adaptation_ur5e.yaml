# The adaptation scenarios of configs/adaptation.yaml on the UR5e (its settings as in
# configs/arms/ur5e.yaml): 100 trials, a budget of 150 primitives, each scenario a study per controller.
#   kmfdq adapt configs/adaptation_ur5e.yaml --out runs/adaptation_ur5e
trials:
  budget: 150
arm:
  preset: ur5e
controller:
  memory: 256                 # ≥ initial_explore + budget + reexplore_max
  explore_scale: 0.03
  step_cap: 0.05
controllers: [kmfdq, broyden, kmf_linear, model_based]
scenarios:
  - name: none
  - name: link3_x2                # the forearm (DH row 3, 0.392 m) twice as long
    events: [{at: 15, link_scale: [1.0, 1.0, 2.0, 1.0, 1.0, 1.0]}]
  - name: tool_0.2m               # a 0.2 m rigid extension along the flange axis
    events: [{at: 15, tool: [0.0, 0.0, 0.2]}]
  - name: joint2_35deg            # the shoulder bent by 35°
    events: [{at: 15, joint_offset_deg: [0.0, 35.0, 0.0, 0.0, 0.0, 0.0]}]
  - name: camera
    observation: {noise_position_mm: 1.0, noise_orientation_deg: 0.5}
    set: [task.confirm=2]
