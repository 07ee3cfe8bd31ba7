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


def _existing(path, key: Optional[str], what: str) -> str:
    text = os.fspath(path)
    if not os.path.isfile(text):
        raise InputError(f"{key}: {what} file {text} not found" if key else f"{text}: {what} file not found")
    return text


def _read(text: str, key: Optional[str]) -> np.ndarray:
    try:
        return _read_still(text)
    except InputError as exc:
        if key:  # name the config key too: the message then says which input to fix
            raise InputError(f"{key}: {exc}") from None
        raise


def load_image(path, *, key: Optional[str] = None) -> torch.Tensor:
    """Read one image as RGBA.

    Args:
        path: a PNG or JPEG file (palette + tRNS, gray + alpha, RGB, RGBA, 16-bit gray...).
        key: the config key or argument the path came from, named in error messages.

    Returns:
        ``(4, H, W)`` float32 RGBA in [0, 1]; alpha is 1 where the file has none.

    Convention: ``image[:, y, x]`` is the pixel at column x (right) and row y (down).

    Raises:
        InputError: the file is missing or not a readable image.
    """
    arr = _read(_existing(path, key, "image"), key)
    return torch.from_numpy(np.array(arr, copy=True)).permute(2, 0, 1).to(torch.float32).div_(255.0)


def load_mask(path, *, threshold: float = 0.5, key: Optional[str] = None) -> torch.Tensor:
    """Read an 8-bit mask (for example AnimatedDrawings' ``mask.png``: 255 = character).

    Colour masks are reduced to their luminance; the alpha channel, if any, is ignored. A mask
    whose values are all 0 or 1 is read as 0/1 (a saved boolean array), not as near-black.

    Args:
        path: a PNG or JPEG mask file.
        threshold: the cut-off in [0, 1] of the gray value (0.5: above 127.5 of 255).
        key: the config key or argument the path came from, named in error messages.

    Returns:
        ``(H, W)`` bool, True where the gray value is above the threshold.

    Raises:
        InputError: the file is missing or not a readable image.
    """
    arr = _read(_existing(path, key, "mask"), key).astype(np.float32)
    # ITU-R 601 luma, as PIL's convert("L"): a gray mask stored as RGB reads the same
    gray = arr[..., 0] * 0.299 + arr[..., 1] * 0.587 + arr[..., 2] * 0.114
    scale = 255.0 if gray.max() > 1.5 else 1.0
    return torch.from_numpy(gray / scale > threshold)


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
