"""torchretarget: move motion from one character to another, with PyTorch.

Two pipelines share this package:

* 2D cartoon motion capture and retargeting: contours, shape context and thin-plate splines track
  key-points through a clip; Igarashi et al.'s as-rigid-as-possible manipulation retargets them.
* Rig-space 3D retargeting: deformation transfer onto a target mesh, then recovery of the target's
  rig parameters, with keyframe refinement.

The public API is re-exported here and imported lazily, so ``import torchretarget`` stays fast.
"""
from __future__ import annotations

import importlib
import os
import sys

if "torch" not in sys.modules:
    # torch's OpenMP threads spin-wait by default; on the many small tensors of this package that
    # stalls them against any other busy process (measured 8.9 s vs 0.75 s for one batch of contour
    # matches on 2 shared cores). Passive waiting costs nothing here; an explicit setting wins.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"

from .core.errors import ConfigError, ConvergenceError, InputError, OutputError, RetargetError, RetargetWarning

# public name -> module that defines it
_API = {
    # configs and runs
    "load_config": "torchretarget.config",
    "execute": "torchretarget.pipelines",
    # 2D capture
    "load_frames": "torchretarget.io.frames",
    "foreground_masks": "torchretarget.image.foreground",
    "outer_contours": "torchretarget.contour.extract",
    "shape_context": "torchretarget.match.shape_context",
    "chi2_cost": "torchretarget.match.shape_context",
    "match_shapes": "torchretarget.match.shape_match",
    "fit_tps": "torchretarget.warp.tps",
    "tps_transform": "torchretarget.warp.tps",
    "track_keypoints": "torchretarget.track.keypoints",
    "synthetic_cartoon": "torchretarget.synthetic.cartoon",
    # 2D retargeting
    "triangulate_silhouette": "torchretarget.mesh2d.triangulate",
    "ARAPDeformer": "torchretarget.warp.arap",
    "render_textured": "torchretarget.render.texture",
    "map_motion": "torchretarget.mesh2d.motion",
    "retarget_capture": "torchretarget.pipelines.cartoon_retarget",
    # 3D rigs and recovery
    "load_rig": "torchretarget.rig",
    "sample_animation": "torchretarget.rig",
    "Rig": "torchretarget.rig",
    "BlackBoxRig": "torchretarget.rig",
    "save_animation": "torchretarget.rig",
    "recover_rig_params": "torchretarget.recover",
    "refine_rig_params": "torchretarget.recover.refine",
    "refine_keypoints": "torchretarget.track.refine",
    "refine_run": "torchretarget.pipelines.refine",
    # 3D transfer
    "deformation_transfer": "torchretarget.transfer",
    "DeformationTransfer": "torchretarget.transfer",
    "correspond": "torchretarget.transfer",
    "load_mesh": "torchretarget.io.mesh",
    "load_mesh_sequence": "torchretarget.io.mesh",
    "retarget_rig": "torchretarget.pipelines.rig_retarget",
    # option types shared by configs and the API (the config sections themselves)
    "TransferOptions": "torchretarget.config.rig_retarget",
    "RetargetRecoveryOptions": "torchretarget.config.rig_retarget",
    "RecoveryOptions": "torchretarget.config.rig_recovery",
}

__all__ = ["__version__", "RetargetError", "ConfigError", "InputError", "ConvergenceError", "OutputError",
           "RetargetWarning", *_API]


def __getattr__(name: str):
    module = _API.get(name)
    if module is None:
        raise AttributeError(f"module 'torchretarget' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(__all__)
