# AnimatedDrawings' jumping (fair1 performer, 120 fps, rendered at 30) onto the drawn char3: the root
# rises with the jump (scaled hip height to hip height), the feet never sink below frame 0's ground.
task: motion_to_drawing
name: jumping_char3
motion:
  bvh: ../../shared/data/motion/bvh/ad-fair1-jumping.bvh
  fps: 30
character:
  folder: ../../shared/data/characters/animated-drawings/char3
