# Sumner & Popovic's ten horse poses onto the camel (separate poses: no temporal term, w5 null means 0).
#   torchretarget run configs/deformation_transfer_horse_camel.yaml
# Paths are relative to this file. Only what differs from the defaults would be needed; the weights
# are written out to show the thesis's values.
task: deformation_transfer
name: horse_camel
source:
  reference: ../../shared/data/meshes/sumner/horse_ref.obj
  poses: ../../shared/data/meshes/sumner/horse-*.obj     # horse-01 .. horse-10, natural order
target:
  reference: ../../shared/data/meshes/sumner/camel_ref.obj
markers:
  file: ../../shared/data/meshes/sumner/horse_camel.cons  # 107 pairs, 0-based
weights: {w1: 1.0, w2: 1.0, w3: 2.0, w4: 1.0}   # w5 (temporal) null: 0 for these separate poses
output:
  view: side
