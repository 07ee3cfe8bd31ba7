# AnimatedDrawings' dab (fair1 performer, 30 fps, z up) onto the drawn char2, seen from the front.
# Run: torchretarget run configs/motion_to_drawing_dab_char2.yaml
task: motion_to_drawing
name: dab_char2
motion:
  bvh: ../../shared/data/motion/bvh/ad-fair1-dab.bvh
character:
  folder: ../../shared/data/characters/animated-drawings/char2
projection:
  groups:  # the arms on the plane that keeps most of their motion; shoulders and the rest frontal
    - {name: arms, method: pca, joints: [left_elbow, left_hand, right_elbow, right_hand]}
