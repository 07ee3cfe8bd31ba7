# Capture the built-in synthetic walk (no data needed): `torchretarget run configs/cartoon_synthetic.yaml`.
# Every key not named here takes its default; `torchretarget validate` prints them all.
task: cartoon
name: cartoon-synthetic
source:
  frames: null            # null: generate the synthetic articulated character
  synthetic:
    n_frames: 48
    width: 256
    height: 256
    motion: walk
  keypoints: {}           # empty: track every joint of the synthetic character
capture:
  contour:
    n_points: 150
  tracking:
    anchor: first
