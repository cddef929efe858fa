# Adaptation (paper arm): a kinematic change at primitive 15, or a noisy camera, for every controller on
# identical trials; the controllers are never told.
#   kmfdq adapt configs/adaptation.yaml --out runs/adaptation
trials:
  budget: 150
  start_low_deg: [-180, -150, -150]
  start_high_deg: [180, 150, 150]
  target_low_deg: [-180, -150, -150]
  target_high_deg: [180, 150, 150]
controller:
  memory: 200                 # (the derived default would be 224)
controllers: [kmfdq, broyden, kmf_linear, model_based, calibrating]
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
    set: [task.confirm=2]         # hold after a second look within σ (docs/adaptation.md)
