# Recover CesiumMan's own walk as parameters of its default rig (19 FK joints, translations of the
# root and of the 6 joints the walk translates, scales of the 2 it scales: 84 parameters), with the
# thesis's weights.
#   torchretarget run configs/rig_recovery_cesiumman.yaml
# Paths are relative to this file. The desired meshes are the glTF walk evaluated exactly, every
# channel of which the default rig represents; metrics.json reports the error relative to the
# bounding-box diagonal.
task: rig_recovery
name: cesiumman_walk
model:
  path: ../../shared/data/rigged/CesiumMan.glb
  controllers: null     # the default rig; see docs/rigs.md for a controllers YAML
desired:
  animation: null       # the file's only animation
  fps: 30
first_frame:
  source: animation     # the walk's first frame, as the user-given first frame of the thesis
recovery:
  wu: 5000.0
  ws: 0.01
  solve: []             # all 84 parameters
  mode: per_frame
output:
  animation_name: recovered
