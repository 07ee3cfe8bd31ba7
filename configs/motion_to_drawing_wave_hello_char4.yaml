# AnimatedDrawings' wave hello (fair1 performer, 120 fps, rendered at 30) onto the drawn char4, with a
# stiff torso (rigidity 10 on the triangles nearest the torso joint: AnimatedDrawings' issue 229).
task: motion_to_drawing
name: wave_hello_char4
motion:
  bvh: ../../shared/data/motion/bvh/ad-fair1-wave_hello.bvh
character:
  folder: ../../shared/data/characters/animated-drawings/char4
  arap:
    rigidity: {torso: 10}
