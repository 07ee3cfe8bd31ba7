# Capture the built-in synthetic walk and retarget it onto the built-in target character (what
# `torchretarget demo` runs): `torchretarget run configs/cartoon_synthetic_retarget.yaml`.
task: cartoon
name: synthetic-retarget
source:
  frames: null            # the generated articulated character
  synthetic: {n_frames: 48, width: 256, height: 256, motion: walk}
target:
  image: null             # the generated target character (other proportions and colours)
  arap:
    rigidity: {neck: 5.0, pelvis: 5.0}   # a stiffer torso than the limbs
