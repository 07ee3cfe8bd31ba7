"""image stage: foreground masks (background models, kornia preprocessing, clean-up)."""
from .foreground import binary_closing, binary_opening, foreground_masks, foreground_stats, structuring_element

__all__ = ["foreground_masks", "foreground_stats", "binary_opening", "binary_closing", "structuring_element"]
