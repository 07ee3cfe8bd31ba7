# CMU 131_01 (start, walk, stop; 994 frames at 120 fps, rendered at 30) onto the drawn char1. The walk
# goes forward, so the legs and arms are drawn on the plane that keeps their swing (PCA: sagittal) and
# the root moves sideways in the picture; the canvas grows to hold the whole walk.
task: motion_to_drawing
name: cmu_walk_char1
motion:
  bvh: ../../shared/data/motion/bvh/cmu-131_01.bvh
  fps: 30
character:
  folder: ../../shared/data/characters/animated-drawings/char1
projection:
  method: sagittal
  groups:
    - {name: arms, method: pca, joints: [left_shoulder, left_elbow, left_hand, right_shoulder, right_elbow, right_hand]}
    - {name: legs, method: pca, joints: [left_hip, left_knee, left_foot, right_hip, right_knee, right_foot]}
