"""io stage: reading clips, images and masks; writing outputs atomically.

Frames and images (``io.frames``, ``io.images``) and BVH motion capture (``io.bvh``) are re-exported
here; the other io modules are imported by their own names.
"""
from .bvh import BVHMotion, load_bvh
from .frames import Clip, load_frames
from .images import load_image, load_mask, write_masks

__all__ = ["BVHMotion", "load_bvh", "Clip", "load_frames", "load_image", "load_mask", "write_masks"]
