# CMU 131_01's walk onto the quadruped char6, drawn from the side. The automatic mapping drives the hind
# legs by the performer's legs and the front legs by the other side's legs (a trot); the bones turn by
# their rotation since the clip's first frame (the performer standing), so the drawn body stays level
# (absolute directions would stand it up along the performer's spine), seen from the side. The hips
# turn with the root (mappings/char6_quadruped.yaml).
task: motion_to_drawing
name: cmu_walk_char6
motion:
  bvh: ../../shared/data/motion/bvh/cmu-131_01.bvh
  fps: 30
  mapping: mappings/char6_quadruped.yaml
character:
  folder: ../../shared/data/characters/animated-drawings/char6
projection:
  method: sagittal
  reference: first_frame
