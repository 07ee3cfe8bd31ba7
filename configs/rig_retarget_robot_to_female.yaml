# Rig-space retargeting (thesis chapter 3, figure 3.2): RobotExpressive's Walking onto
# Quaternius's Casual Female, as the female rig's parameters per frame.
#   torchretarget run configs/rig_retarget_robot_to_female.yaml
#   torchretarget run configs/rig_retarget_robot_to_female.yaml --set source.stop=null   # the whole clip
# Both skeletons share joint names (Hips, Torso, UpperArm.L, ...), so the markers are derived from
# them (see docs/rig_retarget.md); paths are relative to this file.
task: rig_retarget
name: robot_to_female
source:
  path: ../../shared/data/rigged/RobotExpressive.glb
  animation: Walking          # or Running, Dance, Wave, ...
  fps: 30
  stop: 12                    # a short clip so the example runs in about a minute; null: all frames
target:
  path: ../../shared/data/rigged/QuaterniusCasualFemale.glb
first_frame:
  solve: true                 # frame 0 recovered from the transferred source frame 0 (the rest pose is a T-pose)
  values: {}                  # e.g. {Head.rx: 0.1}: parameter name -> value (start of the solve, or as given)
weights: {w1: 1.0, w2: 1.0, w3: 2.0, w4: 1.0, w5: 1.0}   # the thesis's values
# The desired chest as the skin makes it, so the rig reaches it (issue 13, docs/rig_retarget.md "session 8,
# second round"): the skin blend's pull raised on the chest, shoulders and forearms, lowered on the legs
# (their stretch makes the room), the chest's scaled up per clip (x1..3) while the desired stretch p95
# stays within 1.49x the source's. Worst vertex 1.35-2.12 % on the six clips (defaults 2.41-3.11 %).
desired:
  skin_pull_joints: {Torso: 0.35, Abdomen: 0.35, "Shoulder.*": 0.35, "LowerArm.*": 0.35,
                     "UpperLeg.*": 0.08, "LowerLeg.*": 0.08, Hips: 0.08}
  skin_pull_stretch: 1.49
  skin_pull_scaled: [Torso, Abdomen, "Shoulder.*"]
recovery:
  wu: 5000.0
  ws: 0.01
  # 4 reweighted rounds on the vertices over 1.5 % (what the source does not move held): the worst vertex
  # 0.1-0.6 points lower; costs the recovery 3-6x its time (0: none, the least-squares fit alone)
  reweight: 4
output:
  gif_size: 256               # per panel; two rows: front and side (output.second_view)
