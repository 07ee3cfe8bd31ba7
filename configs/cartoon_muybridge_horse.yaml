# Muybridge's galloping horse (13 frames, 400x300, gray + alpha) from ../shared/data.
task: cartoon
name: muybridge-horse
source:
  frames: ../../shared/data/cartoon/muybridge-horse/horse_*.png
  fps: 13
  keypoints:              # marked on horse_01.png, pixels, x right, y down
    head: [355, 130]
    withers: [265, 125]
    croup: [115, 135]
    tail: [40, 145]
    belly: [200, 170]
    front_hoof: [163, 283]
    hind_hoof: [118, 250]
capture:
  foreground:
    method: alpha
