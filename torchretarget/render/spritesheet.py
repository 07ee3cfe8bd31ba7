"""Sprite sheets: the frames of an animation in one image, with a JSON frame table, for game engines.

``spritesheet.png`` holds the frames row by row (left to right, top to bottom), RGBA with a transparent
background when the frames have alpha; ``spritesheet.json`` beside it follows the widely read "JSON
array" layout (TexturePacker, Phaser, Aseprite exports): ``frames`` is a list of
``{"filename", "frame": {"x", "y", "w", "h"}, "duration"}`` (pixels, x right, y down from the sheet's
top-left corner; duration in milliseconds) and ``meta`` gives the image file, its size, the grid and
the frame rate.
"""
from __future__ import annotations

import math
import pathlib
from typing import Optional

import numpy as np

from ..core.errors import InputError
from ..io.animation import PNG_COMPRESS_LEVEL, to_uint8_frames
from ..io.files import atomic_path, write_json

__all__ = ["sheet_layout", "write_spritesheet"]


def sheet_layout(n_frames: int, columns: Optional[int] = None) -> tuple:
    """``(rows, columns)`` of the grid: ``columns`` given, else the smallest about-square grid."""
    if n_frames < 1:
        raise InputError(f"frames: expected at least one frame, got {n_frames}")
    if columns is None:
        columns = math.ceil(math.sqrt(n_frames))
    elif not isinstance(columns, int) or columns < 1:
        raise InputError(f"columns: expected an integer >= 1, got {columns!r}")
    columns = min(columns, n_frames)
    return math.ceil(n_frames / columns), columns


def write_spritesheet(path, frames, fps: float = 12.0, columns: Optional[int] = None,
                      name: str = "frame") -> dict:
    """Write ``path`` (PNG) and ``path`` with ``.json`` (the frame table), each atomically.

    Args:
        path: the sheet's PNG path.
        frames: ``(F, C, H, W)`` floats in [0, 1] (C = 3 or 4) or ``(F, H, W, C)`` uint8.
        fps: frame rate (each frame's duration is ``1000 / fps`` ms).
        columns: frames per row (default: about square).
        name: frame names are ``{name}_{index:04d}``.

    Returns:
        The frame table written to the JSON file.
    """
    import imageio.v3 as iio
    if not fps > 0:
        raise InputError(f"fps: expected a positive frame rate, got {fps!r}")
    arr = to_uint8_frames(frames)  # (F, H, W, C)
    F, H, W, C = arr.shape
    rows, cols = sheet_layout(F, columns)
    sheet = np.zeros((rows * H, cols * W, C), dtype=np.uint8)  # unused cells stay transparent (or black)
    table = []
    for i in range(F):
        r, c = divmod(i, cols)
        sheet[r * H:(r + 1) * H, c * W:(c + 1) * W] = arr[i]
        table.append({"filename": f"{name}_{i:04d}", "frame": {"x": c * W, "y": r * H, "w": W, "h": H},
                      "duration": round(1000.0 / fps, 3)})
    path = pathlib.Path(path)
    with atomic_path(path) as tmp:
        iio.imwrite(tmp, sheet, extension=".png", compress_level=PNG_COMPRESS_LEVEL)
    out = {"frames": table, "meta": {"image": path.name, "size": {"w": cols * W, "h": rows * H},
                                     "grid": {"rows": rows, "columns": cols}, "frame_size": {"w": W, "h": H},
                                     "fps": float(fps), "format": "RGBA8888" if C == 4 else "RGB888"}}
    write_json(path.with_suffix(".json"), out)
    return out
