# AnimatedDrawings' zombie walk (fair1 performer, 30 fps) onto the drawn char2: the arms reach forward,
# so the forearms and upper arms are drawn from the side (sagittal) and foreshortened, the legs on their
# PCA plane; the shoulders and hips (bones across the drawing) stay frontal.
task: motion_to_drawing
name: zombie_char2
motion:
  bvh: ../../shared/data/motion/bvh/ad-fair1-zombie.bvh
character:
  folder: ../../shared/data/characters/animated-drawings/char2
projection:
  foreshortening: true
  groups:
    - {name: arms, method: sagittal, joints: [left_elbow, left_hand, right_elbow, right_hand]}
    - {name: legs, method: pca, joints: [left_knee, left_foot, right_knee, right_foot]}
