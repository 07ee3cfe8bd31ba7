# AnimatedDrawings' jumping jacks (CMU, 30 fps) onto the drawn char1, seen from the front.
task: motion_to_drawing
name: jumping_jacks_char1
motion:
  bvh: ../../shared/data/motion/bvh/ad-cmu1-jumping_jacks.bvh
character:
  folder: ../../shared/data/characters/animated-drawings/char1
