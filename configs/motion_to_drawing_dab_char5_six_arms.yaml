# AnimatedDrawings' dab onto the six-armed char5. The automatic mapping gives each arm of a side that
# side's BVH arm; with reference: rest every drawn arm turns by the performer's arm's rotation since
# the BVH's T-pose and keeps its own drawn angle, so the three arms of a side move together as a fan
# (absolute directions would stack them on one line).
task: motion_to_drawing
name: dab_char5
motion:
  bvh: ../../shared/data/motion/bvh/ad-fair1-dab.bvh
character:
  folder: ../../shared/data/characters/animated-drawings/char5
projection:
  reference: rest
