"""Rigs: skeletons, skinning, controllers, the differentiable :class:`Rig` and the :class:`BlackBoxRig`."""
from .blackbox import BlackBoxRig
from .rig import Rig, RigBase, RigOutput, load_rig, sample_animation, save_animation
from .skinning import linear_blend_skinning
from .skeleton import Skeleton

__all__ = ["Rig", "RigBase", "RigOutput", "BlackBoxRig", "load_rig", "sample_animation", "save_animation", "linear_blend_skinning",
           "Skeleton"]
