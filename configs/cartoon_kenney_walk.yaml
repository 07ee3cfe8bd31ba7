# Kenney's maleAdventurer walk cycle (8 frames, 96x128, transparent PNGs) from ../shared/data.
task: cartoon
name: kenney-walk
source:
  frames: ../../shared/data/cartoon/kenney-toon/maleAdventurer_walk*.png
  fps: 8
  keypoints:              # marked on maleAdventurer_walk0.png, pixels, x right, y down
    head: [48, 55]
    pelvis: [48, 100]
    left_hand: [21, 100]
    right_hand: [75, 97]
    left_foot: [31, 119]
    right_foot: [67, 117]
capture:
  foreground:
    method: alpha
