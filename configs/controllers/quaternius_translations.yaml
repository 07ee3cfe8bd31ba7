# Controllers for Quaternius rigs (RobotExpressive, Casual Female): the default rig (FK for every
# joint, root translation, morphs) plus the joint translations their clips animate (feet, body,
# hips, upper legs, shoulders), which the default rig lacks. Used by
#   python scripts/eval_rig_retarget.py --set source.controllers=configs/controllers/quaternius_translations.yaml \
#       --set target.controllers=configs/controllers/quaternius_translations.yaml
# to measure the parameter chooser with every animated channel (until the default rig has them).
include_default: true
controllers:
  - {type: translation, joint: Body}
  - {type: translation, joint: Hips}
  - {type: translation, joint: Foot.L}
  - {type: translation, joint: Foot.R}
  - {type: translation, joint: UpperLeg.L}
  - {type: translation, joint: UpperLeg.R}
  - {type: translation, joint: Shoulder.L}
  - {type: translation, joint: Shoulder.R}
