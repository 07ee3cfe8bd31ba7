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
recovery:
  wu: 5000.0
  ws: 0.01
output:
  gif_size: 256               # per panel; two rows: front and side (output.second_view)
