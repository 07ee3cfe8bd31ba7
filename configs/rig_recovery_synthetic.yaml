# Recover the rig parameters of the built-in synthetic rigged cylinder from its own "Bend" animation.
# Needs no data:  torchretarget run configs/rig_recovery_synthetic.yaml
# The model is generated into the run folder (model.glb); the desired meshes are its animation,
# evaluated exactly; the first frame's parameters are the animation's own.
task: rig_recovery
name: rig_recovery_synthetic
model:
  path: null            # null: the synthetic cylinder (3 joints, 1 morph target)
desired:
  animation: Bend
  fps: 30
recovery:
  wu: 5000.0            # thesis values
  ws: 0.01
