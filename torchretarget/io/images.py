"""Single images and masks: reading a target image or a mask, writing masks for inspection."""
from __future__ import annotations

import os
import pathlib
from typing import List, Optional, Sequence

import numpy as np
import torch

from ..core.checks import as_tensor
from ..core.errors import InputError
from .animation import write_png_frames
from .frames import _read_still


def load_image(path) -> torch.Tensor:
    """Read one image as RGBA.

    Args:
        path: a PNG or JPEG file (palette + tRNS, gray + alpha, RGB, RGBA, 16-bit gray...).

    Returns:
        ``(4, H, W)`` float32 RGBA in [0, 1]; alpha is 1 where the file has none.

    Convention: ``image[:, y, x]`` is the pixel at column x (right) and row y (down).

    Raises:
        InputError: the file is missing or not a readable image.
    """
    text = os.fspath(path)
    if not os.path.isfile(text):
        raise InputError(f"{text}: image file not found")
    arr = _read_still(text)
    return torch.from_numpy(np.array(arr, copy=True)).permute(2, 0, 1).to(torch.float32).div_(255.0)


def load_mask(path) -> torch.Tensor:
    """Read an 8-bit mask (for example AnimatedDrawings' ``mask.png``: 255 = character).

    Colour masks are reduced to their luminance; the alpha channel, if any, is ignored.

    Args:
        path: a PNG or JPEG mask file.

    Returns:
        ``(H, W)`` bool, True where the gray value is > 127.

    Raises:
        InputError: the file is missing or not a readable image.
    """
    text = os.fspath(path)
    if not os.path.isfile(text):
        raise InputError(f"{text}: mask file not found")
    arr = _read_still(text).astype(np.float32)
    # ITU-R 601 luma, as PIL's convert("L"): a gray mask stored as RGB reads the same
    gray = arr[..., 0] * 0.299 + arr[..., 1] * 0.587 + arr[..., 2] * 0.114
    return torch.from_numpy(gray > 127.5)


def _png_name(name: str) -> str:
    stem, ext = os.path.splitext(name)
    return (stem if ext.lower() in (".png", ".jpg", ".jpeg", ".gif") else name) + ".png"


def write_masks(folder, masks, names: Optional[Sequence[str]] = None) -> List[pathlib.Path]:
    """Write one 8-bit PNG per mask (0 background, 255 foreground), each atomically.

    Args:
        folder: output folder (created if missing).
        masks: ``(F, H, W)`` bool (or 0/1) masks.
        names: F frame names; the extension is replaced by ``.png`` (``walk0.png`` stays
            ``walk0.png``, ``frame_0003`` becomes ``frame_0003.png``). Default ``mask_0000.png``...

    Returns:
        The written paths, in frame order.

    Raises:
        InputError: masks is not ``(F, H, W)``, or names has the wrong length or repeats a name.
    """
    m = as_tensor(masks, "masks")
    if m.dim() != 3:
        raise InputError(f"masks: expected shape FxHxW, got {tuple(m.shape)}")
    if names is not None:
        names = list(names)
        if len(names) != m.shape[0]:
            raise InputError(f"names: expected {m.shape[0]} names (one per mask), got {len(names)}")
        files = [_png_name(str(n)) for n in names]
        if len(set(files)) != len(files):
            raise InputError(f"names: expected distinct file names, got repeats in {files}")
    else:
        files = [f"mask_{i:04d}.png" for i in range(m.shape[0])]
    arr = ((m != 0).cpu().numpy().astype(np.uint8) * 255)[..., None]  # (F, H, W, 1) uint8
    return write_png_frames(folder, arr, files)
