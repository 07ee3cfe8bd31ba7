# AnimatedDrawings' dab (fair1 performer, 30 fps, z up) onto the drawn char2, seen from the front.
# Run: torchretarget run configs/motion_to_drawing_dab_char2.yaml
task: motion_to_drawing
name: dab_char2
motion:
  bvh: ../../shared/data/motion/bvh/ad-fair1-dab.bvh
character:
  folder: ../../shared/data/characters/animated-drawings/char2
projection:
  groups:  # the arms on the plane that keeps most of their motion (AnimatedDrawings' fair1 groups)
    - {name: arms, method: pca, joints: [left_shoulder, left_elbow, left_hand, right_shoulder, right_elbow, right_hand]}
