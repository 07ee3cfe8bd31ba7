"""Reading a clip: a folder or glob of PNG/JPEG frames, an animated GIF, an MP4, or one image.

Every source becomes one batched ``(F, 4, H, W)`` float32 RGBA tensor in [0, 1], with alpha 1
where the source has no transparency, so later stages see one format whatever came in.
"""
from __future__ import annotations

import glob as _glob
import os
import pathlib
import re
from typing import List, NamedTuple, Optional, Sequence, Tuple, Union

import numpy as np
import torch

from ..core.errors import InputError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
VIDEO_SUFFIXES = (".mp4", ".m4v", ".mov", ".avi", ".mkv", ".webm")
_GLOB_CHARS = re.compile(r"[*?\[]")


class Clip(NamedTuple):
    """A loaded clip.

    Attributes:
        images: ``(F, 4, H, W)`` float32 RGBA in [0, 1]; alpha is 1 where the source has none.
        names: F frame names: file names for image folders and globs, ``frame_0000``-style source
            indices for GIF and MP4 (the index in the source, before ``start``/``step``).
        fps: frame rate of the returned frames (the source's divided by ``step``), or None when
            the source has none (image folders).
        has_alpha: True when the source had real transparency (some pixel with alpha < 1).
        source: the path (or pattern) the clip was read from.
    """

    images: torch.Tensor
    names: List[str]
    fps: Optional[float]
    has_alpha: bool
    source: str


def natural_key(name: str) -> Tuple:
    """Sort key putting ``walk2`` before ``walk10`` (digit runs compare as numbers)."""
    parts = re.split(r"(\d+)", name)
    return tuple((0, int(p), p) if p.isdigit() else (1, p.lower(), p) for p in parts)


def _check_selection(start, stop, step) -> None:
    for arg, value in (("start", start), ("step", step)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise InputError(f"{arg}: expected an integer, got {value!r}")
    if stop is not None and (isinstance(stop, bool) or not isinstance(stop, (int, np.integer))):
        raise InputError(f"stop: expected an integer or None, got {stop!r}")
    if start < 0:
        raise InputError(f"start: expected a value >= 0, got {start}")
    if stop is not None and stop < 1:
        raise InputError(f"stop: expected a value >= 1 or None, got {stop}")
    if step < 1:
        raise InputError(f"step: expected a value >= 1, got {step}")


def _selected(n: int, start: int, stop: Optional[int], step: int, source: str) -> range:
    sel = range(n)[start:stop:step]
    if len(sel) == 0:
        raise InputError(f"{source}: empty selection: start={start}, stop={stop}, step={step} select no frame "
                         f"of the {n} available")
    return sel


def _to_rgba_uint8(img, path: str) -> np.ndarray:
    """``(H, W, 4)`` uint8 from a PIL image of any mode (palette+tRNS, LA, 16-bit gray...)."""
    mode = img.mode
    if mode in ("I;16", "I;16B", "I;16L", "I", "F"):
        # 16-bit / integer / float gray: PIL's convert would clip, scale by the type's range instead
        arr = np.asarray(img)
        if arr.dtype == np.uint16 or mode.startswith("I;16"):
            gray = arr.astype(np.float64) / 65535.0
        elif arr.dtype.kind == "f":
            gray = np.clip(arr.astype(np.float64), 0.0, 1.0)
        else:
            top = max(float(arr.max()), 1.0)
            gray = arr.astype(np.float64) / (65535.0 if top > 255 else 255.0)
        g = (np.clip(gray, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
        return np.dstack([g, g, g, np.full_like(g, 255)])
    if mode == "P" and "transparency" in img.info:
        img = img.convert("RGBA")  # tRNS: the palette's transparency becomes alpha
    elif mode != "RGBA":
        img = img.convert("RGBA")
    arr = np.asarray(img)
    if arr.ndim != 3 or arr.shape[2] != 4:
        raise InputError(f"{path}: cannot convert image of mode {mode} to RGBA (got shape {arr.shape})")
    return arr


def _read_still(path: str) -> np.ndarray:
    from PIL import Image
    try:
        with Image.open(path) as img:
            img.load()  # decode now: a truncated or corrupt file fails here, not later
            return _to_rgba_uint8(img, path)
    except InputError:
        raise
    except FileNotFoundError:
        raise InputError(f"{path}: frame file not found") from None
    except Exception as exc:  # PIL raises many types for corrupt data (OSError, SyntaxError, ValueError...)
        raise InputError(f"{path}: unreadable or corrupt image ({type(exc).__name__}: {exc})") from None


def _check_sizes(arrays: Sequence[np.ndarray], names: Sequence[str], source: str) -> None:
    h0, w0 = arrays[0].shape[:2]
    for arr, name in zip(arrays, names):
        h, w = arr.shape[:2]
        if (h, w) != (h0, w0):
            raise InputError(f"{source}: frame {name} is {w}x{h} (WxH) but the first frame {names[0]} is "
                             f"{w0}x{h0}; all frames must have the same size")


def _stack(arrays: Sequence[np.ndarray]) -> Tuple[torch.Tensor, bool]:
    """``(F, 4, H, W)`` float32 from uint8 ``(H, W, 4)`` arrays; and whether any alpha is below 1."""
    stack = np.stack(arrays)
    has_alpha = bool((stack[..., 3] < 255).any())
    # reorder while still 1 byte per value, then convert: a quarter of the memory traffic
    images = torch.from_numpy(stack).permute(0, 3, 1, 2).contiguous().to(torch.float32).div_(255.0)
    return images, has_alpha


def _display_names(paths: Sequence[str]) -> List[str]:
    """Base names, or paths relative to the common folder when base names collide (globs over folders)."""
    base = [os.path.basename(p) for p in paths]
    if len(set(base)) == len(base):
        return base
    common = os.path.commonpath([os.path.abspath(p) for p in paths])
    return [os.path.relpath(os.path.abspath(p), common) for p in paths]


def _load_files(paths: Sequence[str], source: str, start, stop, step) -> Clip:
    sel = _selected(len(paths), start, stop, step, source)
    chosen = [paths[i] for i in sel]
    names = _display_names(paths)
    chosen_names = [names[i] for i in sel]
    if len(chosen) >= 8:
        # PIL decodes without the GIL: a few threads overlap decoding; map keeps the order, so the
        # first bad file in order is the one reported
        from concurrent.futures import ThreadPoolExecutor
        with ThreadPoolExecutor(max_workers=min(4, os.cpu_count() or 1)) as pool:
            arrays = list(pool.map(_read_still, chosen))
    else:
        arrays = [_read_still(p) for p in chosen]
    _check_sizes(arrays, chosen_names, source)
    images, has_alpha = _stack(arrays)
    return Clip(images, chosen_names, None, has_alpha, source)


def _gif_durations(path: str, sel: range) -> List[float]:
    """Per-frame durations in ms of the selected GIF frames (one pass over the file)."""
    from PIL import Image
    out = []
    with Image.open(path) as img:
        for i in sel:
            img.seek(i)
            out.append(float(img.info.get("duration", 0) or 0))
    return out


def _load_gif(path: str, start, stop, step) -> Clip:
    import imageio.v3 as iio
    try:
        n = iio.improps(path, index=None).n_images
        sel = _selected(n, start, stop, step, path)
        wanted = set(sel)
        arrays = []
        # mode RGBA: Pillow composites each frame (disposal, palette transparency) onto the canvas
        for i, frame in enumerate(iio.imiter(path, plugin="pillow", mode="RGBA")):
            if i in wanted:
                arrays.append(np.ascontiguousarray(frame))
            if i >= sel[-1]:
                break
        durations = _gif_durations(path, sel)
    except InputError:
        raise
    except Exception as exc:
        raise InputError(f"{path}: unreadable or corrupt GIF ({type(exc).__name__}: {exc})") from None
    if len(arrays) != len(sel):
        raise InputError(f"{path}: GIF announced {n} frames but only {len(arrays)} of the selected could be read")
    names = [f"frame_{i:04d}" for i in sel]
    images, has_alpha = _stack(arrays)
    positive = [d for d in durations if d > 0]
    fps = (1000.0 / float(np.mean(positive)) / step) if positive else None
    return Clip(images, names, fps, has_alpha, path)


def _load_video(path: str, start, stop, step) -> Clip:
    import imageio.v2 as iio2
    try:
        reader = iio2.get_reader(path, format="FFMPEG")
    except Exception as exc:
        raise InputError(f"{path}: unreadable video ({type(exc).__name__}: {exc})") from None
    arrays, indices = [], []
    try:
        meta = reader.get_meta_data()
        fps = meta.get("fps")
        fps = float(fps) / step if fps and np.isfinite(fps) and fps > 0 else None
        for i, frame in enumerate(reader):
            if stop is not None and i >= stop:
                break
            if i >= start and (i - start) % step == 0:
                arr = np.asarray(frame)
                if arr.ndim == 2:
                    arr = np.dstack([arr, arr, arr])
                arrays.append(np.dstack([arr[..., :3], np.full(arr.shape[:2], 255, np.uint8)]))
                indices.append(i)
    except Exception as exc:
        raise InputError(f"{path}: unreadable or corrupt video frame after frame {len(arrays)} "
                         f"({type(exc).__name__}: {exc})") from None
    finally:
        reader.close()
    if not arrays:
        raise InputError(f"{path}: empty selection: start={start}, stop={stop}, step={step} select no frame of "
                         f"the video")
    names = [f"frame_{i:04d}" for i in indices]
    images, _ = _stack(arrays)
    return Clip(images, names, fps, False, path)


def _folder_files(folder: pathlib.Path) -> List[str]:
    files = [str(p) for p in folder.iterdir()
             if p.is_file() and not p.name.startswith(".") and p.suffix.lower() in IMAGE_SUFFIXES]
    return sorted(files, key=lambda p: natural_key(os.path.basename(p)))


def load_frames(path: Union[str, os.PathLike, Sequence[Union[str, os.PathLike]]], start: int = 0,
                stop: Optional[int] = None, step: int = 1) -> Clip:
    """Load a clip as one batched RGBA tensor.

    Accepted sources: a folder of PNG/JPEG frames (natural sort of the file names, so ``walk2``
    comes before ``walk10``; hidden files and other suffixes are ignored), a glob pattern
    (``frames/*.png``, same sort), an explicit list of image paths (kept in the given order), an
    animated GIF (palette transparency kept, fps from the frame durations), a video readable by
    FFMPEG (``.mp4``, ``.mov``...; fps from its metadata, no alpha), or a single image. Palette
    PNGs with a tRNS chunk, gray + alpha and 16-bit gray are converted to RGBA.

    Args:
        path: folder, glob pattern, GIF, video or image file, or a list of image files.
        start: first frame used (index in the sorted source).
        stop: frame after the last one used (None: to the end).
        step: use every ``step``-th frame.

    Returns:
        A :class:`Clip` with ``images (F, 4, H, W)`` float32 in [0, 1].

    Convention: ``images[f, :, y, x]`` is the pixel at column x (right) and row y (down).

    Raises:
        InputError: a missing path, a glob matching nothing, an unreadable or corrupt frame
            (named), frames of different sizes (the first differing frame and both sizes), an
            empty selection after ``start``/``stop``/``step``, or bad ``start``/``stop``/``step``.

    Example:
        >>> clip = load_frames("frames/*.png", step=2)  # doctest: +SKIP
        >>> clip.images.shape  # doctest: +SKIP
        torch.Size([50, 4, 256, 256])
    """
    _check_selection(start, stop, step)
    start, step = int(start), int(step)
    stop = None if stop is None else int(stop)
    if isinstance(path, (list, tuple)):
        if not path:
            raise InputError("path: expected a non-empty list of image files, got an empty list")
        paths = [os.fspath(p) for p in path]
        for p in paths:
            if not os.path.isfile(p):
                raise InputError(f"{p}: frame file not found")
        return _load_files(paths, f"{paths[0]} (list of {len(paths)} files)", start, stop, step)
    if not isinstance(path, (str, os.PathLike)):
        raise InputError(f"path: expected a path, a glob pattern or a list of paths, got {type(path).__name__}")
    text = os.fspath(path)
    p = pathlib.Path(text)
    if p.is_dir():
        files = _folder_files(p)
        if not files:
            raise InputError(f"{text}: folder holds no frame image (expected files ending in "
                             f"{', '.join(IMAGE_SUFFIXES)})")
        return _load_files(files, text, start, stop, step)
    if p.is_file():
        suffix = p.suffix.lower()
        if suffix == ".gif":
            return _load_gif(text, start, stop, step)
        if suffix in VIDEO_SUFFIXES:
            return _load_video(text, start, stop, step)
        return _load_files([text], text, start, stop, step)
    if _GLOB_CHARS.search(text):
        files = [f for f in _glob.glob(text) if os.path.isfile(f)]
        if not files:
            raise InputError(f"{text}: glob pattern matches no file")
        files.sort(key=lambda f: natural_key(os.path.basename(f)))
        return _load_files(files, text, start, stop, step)
    raise InputError(f"{text}: no such file or folder (expected a folder of frames, a glob, a GIF, an MP4 or an "
                     f"image)")
