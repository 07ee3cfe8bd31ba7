# Kenney's maleAdventurer walk onto AnimatedDrawings' char1 (both in ../shared/data). The key-point
# names are char1's char_cfg.yaml joints, read from the folder; the sprite faces us, so its
# screen-left hand is its right.
task: cartoon
name: kenney-to-char1
source:
  frames: ../../shared/data/cartoon/kenney-toon/maleAdventurer_walk*.png
  fps: 8
  keypoints:              # on maleAdventurer_walk0.png, pixels, x right, y down
    neck: [48, 80]
    hip: [48, 100]
    right_hand: [21, 100]
    left_hand: [75, 97]
    right_foot: [31, 119]
    left_foot: [67, 117]
capture:
  foreground: {method: alpha}
target:
  # texture.png, mask.png and char_cfg.yaml: the joints named like the source's key-points are the handles
  character: ../../shared/data/characters/animated-drawings/char1
  arap:
    rigidity: {neck: 5.0, hip: 5.0}
  render:
    margin: 60            # the sprite's bounce moves the drawing; keep it on the canvas
