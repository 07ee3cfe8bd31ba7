"""io stage: reading clips, images and masks; writing outputs atomically.

Frames and images (``io.frames``, ``io.images``) are re-exported here; the other io modules are
imported by their own names.
"""
from .frames import Clip, load_frames
from .images import load_image, load_mask, write_masks

__all__ = ["Clip", "load_frames", "load_image", "load_mask", "write_masks"]
