# Sumner & Popovic's cat poses onto the lion, with the YAML marker file of the data set.
#   torchretarget run configs/deformation_transfer_cat_lion.yaml
task: deformation_transfer
name: cat_lion
source:
  reference: ../../shared/data/meshes/sumner/cat-poses/cat-reference.obj
  poses: ../../shared/data/meshes/sumner/cat-poses/cat-0*.obj   # cat-01 .. cat-09
target:
  reference: ../../shared/data/meshes/sumner/lion-poses/lion-reference.obj
markers:
  file: ../../shared/data/meshes/sumner/markers-cat-lion.yml    # 'source:target' entries, 0-based
weights: {w1: 1.0, w2: 1.0, w3: 2.0, w4: 1.0}   # w5 (temporal) null: 0 for these separate poses
output:
  view: side
