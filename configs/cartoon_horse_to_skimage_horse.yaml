# Muybridge's gallop (../shared/data) onto scikit-image's horse silhouette (built in: the horse is
# the False pixels of skimage.data.horse()).
task: cartoon
name: muybridge-to-skimage-horse
source:
  frames: ../../shared/data/cartoon/muybridge-horse/horse_*.png
  fps: 13
  keypoints:              # on horse_01.png
    head: [355, 130]
    withers: [265, 125]
    croup: [115, 135]
    tail: [40, 145]
    belly: [200, 170]
    front_hoof: [163, 283]
    hind_hoof: [118, 250]
capture:
  foreground: {method: alpha}
target:
  builtin: skimage_horse
  keypoints:              # on skimage.data.horse() (400 x 328)
    head: [355, 75]
    withers: [275, 70]
    croup: [90, 95]
    tail: [30, 150]
    belly: [200, 160]
    front_hoof: [258, 295]
    hind_hoof: [60, 300]
