# CMU 131_01 (start, walk, stop in Michael Jackson's style; 994 frames at 120 fps, rendered at 30) onto
# the drawn char1. The pelvis, shoulders and trunk stay on the frontal plane (their bones lie across the
# drawing); the knees, feet and the root motion are seen from the side (sagittal: the walk goes forward,
# so the character moves to the right), the elbows and hands on the plane that keeps their swing (PCA).
# The bones turn by their rotation since the first frame (the performer standing, arms at the sides):
# char1's arms are drawn held out, and absolute directions would fold them into its round body for the
# whole walk (every frame needed the flip guard, some kept inverted triangles). The canvas grows to hold
# the whole walk.
task: motion_to_drawing
name: cmu_walk_char1
motion:
  bvh: ../../shared/data/motion/bvh/cmu-131_01.bvh
  fps: 30
character:
  folder: ../../shared/data/characters/animated-drawings/char1
projection:
  reference: first_frame
  method: frontal
  groups:
    - {name: legs, method: sagittal, joints: [root, left_knee, left_foot, right_knee, right_foot]}
    - {name: arms, method: pca, joints: [left_elbow, left_hand, right_elbow, right_hand]}
