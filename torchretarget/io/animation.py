"""Writing image sequences: PNG frames, GIF and MP4, each written whole or not at all."""
from __future__ import annotations

import pathlib
from typing import Optional, Sequence

import numpy as np

from ..core.errors import InputError, OutputError
from .files import atomic_path


def to_uint8_frames(frames) -> np.ndarray:
    """``(F, H, W, C)`` uint8 from a tensor/array: ``(F, C, H, W)`` floats in [0, 1] or ``(F, H, W, C)`` uint8.

    One conversion, in torch, for tensors and arrays alike (an array is viewed as a tensor, not copied):
    floats are scaled in their own layout (one new tensor, then in place; float32 or float64 as they come,
    half floats in float32), and only the uint8 result is moved to channels last (a quarter of the bytes)."""
    import torch

    if isinstance(frames, torch.Tensor):
        t = frames.detach().cpu()
    else:
        arr = np.asarray(frames)
        view = arr.flags.writeable and arr.dtype.isnative and all(st >= 0 for st in arr.strides)
        # torch views neither read-only, reversed nor byte-swapped ('>f4') arrays: those are copied, native
        t = torch.from_numpy(arr if view else np.ascontiguousarray(arr, dtype=arr.dtype.newbyteorder("=")))
    if t.dim() == 3:
        t = t[..., None]
    if t.dim() != 4:
        raise InputError(f"frames: expected FxHxWxC or FxCxHxW, got shape {tuple(t.shape)}")
    channels_first = t.shape[1] in (1, 3, 4) and t.shape[-1] not in (1, 3, 4)
    if t.dtype != torch.uint8:
        with torch.no_grad():
            # at least float32: in bfloat16 255.5 rounds to 256, which wraps to 0
            t = t if t.dtype in (torch.float32, torch.float64) else t.double() if not t.is_floating_point() else t.float()
            t = t.clamp(0.0, 1.0).mul_(255.0).add_(0.5).to(torch.uint8)
    if channels_first:
        t = t.permute(0, 2, 3, 1)
    out = t.contiguous().numpy()
    return np.ascontiguousarray(np.repeat(out, 3, axis=-1)) if out.shape[-1] == 1 else out


GIF_WORKERS = 2  # frames quantised at once (Pillow releases the GIL there: most of a GIF's writing time)


def _gif_workers() -> int:
    """``GIF_WORKERS`` where a core is free (load average below the cores), else 1: on a busy machine a
    second thread gets no more CPU and costs switches (0.93x the output time at load 11-14, docs/mocap.md)."""
    import os

    try:
        free = os.getloadavg()[0] + 1 <= (os.cpu_count() or 1)
    except OSError:  # no load average on this platform
        free = True
    return GIF_WORKERS if free else 1


def _quantised(arr: np.ndarray, workers: Optional[int]) -> list:
    """Each ``(H, W, 3)`` uint8 frame as a palette image, as Pillow's GIF writer would make it itself (its
    adaptive median cut, per frame), on ``workers`` threads (None: :func:`_gif_workers`, at most torch's
    threads): the writer then keeps
    them as they are."""
    from PIL import Image

    def one(frame: np.ndarray):
        return Image.fromarray(frame).convert("P", palette=Image.Palette.ADAPTIVE)

    # (None: never more threads than torch is allowed, so a batch's one-thread shots quantise on one)
    if workers is None:
        import torch

        workers = min(_gif_workers(), torch.get_num_threads())
    if workers > 1 and len(arr) > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(min(workers, len(arr)), thread_name_prefix="torchretarget-gif") as pool:
            return list(pool.map(one, arr))
    return [one(f) for f in arr]


def write_gif(path, frames, fps: float = 12.0, loop: int = 0, workers: Optional[int] = None) -> pathlib.Path:
    """An animated GIF (RGB; alpha is composited on white): the bytes Pillow writes for the RGB frames, the
    frames quantised in parallel.

    Args:
        workers: threads quantising the frames: None (``GIF_WORKERS`` where the load average leaves a core
            free, else 1, and never more than torch's threads), or that many (1: the caller's thread alone). The bytes are the same for any number.

    Raises:
        InputError: ``workers`` not None nor an integer >= 1; frames of no image shape, or none.
    """
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, (int, np.integer))
                                or workers < 1):
        raise InputError(f"workers: expected None (threads where a core is free) or an integer >= 1, got "
                         f"{workers!r}")
    arr = to_uint8_frames(frames)
    if len(arr) == 0:  # (Pillow needs a first frame to write)
        raise InputError("frames: expected at least one frame, got 0")
    if arr.shape[-1] == 4:
        a = arr[..., 3:4].astype(np.float32) / 255.0
        arr = (arr[..., :3] * a + 255.0 * (1.0 - a) + 0.5).astype(np.uint8)
    images = _quantised(arr, None if workers is None else int(workers))
    options = {"format": "GIF", "duration": 1000.0 / fps, "loop": loop}
    if len(images) > 1:  # as imageio passes them: one frame is a still GIF
        options.update(save_all=True, append_images=images[1:])
    with atomic_path(path) as tmp:
        images[0].save(tmp, **options)
    return pathlib.Path(path)


def write_mp4(path, frames, fps: float = 12.0) -> pathlib.Path:
    """An H.264 MP4 (yuv420p, so sizes are padded to even numbers; alpha composited on white)."""
    import imageio.v2 as iio2
    arr = to_uint8_frames(frames)
    if arr.shape[-1] == 4:
        a = arr[..., 3:4].astype(np.float32) / 255.0
        arr = (arr[..., :3] * a + 255.0 * (1.0 - a) + 0.5).astype(np.uint8)
    h, w = arr.shape[1:3]
    pad_h, pad_w = h % 2, w % 2
    if pad_h or pad_w:
        arr = np.pad(arr, ((0, 0), (0, pad_h), (0, pad_w), (0, 0)), mode="edge")
    try:
        with atomic_path(path) as tmp:
            with iio2.get_writer(str(tmp), format="FFMPEG", fps=fps, codec="libx264", pixelformat="yuv420p",
                                 macro_block_size=1, ffmpeg_log_level="error") as writer:
                for frame in arr:
                    writer.append_data(frame)
    except (RuntimeError, OSError) as exc:
        if isinstance(exc, OutputError):
            raise
        raise OutputError(f"{path}: cannot write MP4 ({exc})") from None
    return pathlib.Path(path)


PNG_COMPRESS_LEVEL = 1  # zlib level: 2.2x faster than the default 6 for files about 17 % larger (same pixels)


def write_png_frames(folder, frames, names: Optional[Sequence[str]] = None) -> list:
    """One PNG per frame in ``folder`` (``frame_0000.png``... unless ``names`` are given)."""
    import imageio.v3 as iio
    arr = to_uint8_frames(frames)
    folder = pathlib.Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, frame in enumerate(arr):
        name = names[i] if names is not None else f"frame_{i:04d}.png"
        p = folder / name
        with atomic_path(p) as tmp:
            iio.imwrite(tmp, frame, extension=".png", compress_level=PNG_COMPRESS_LEVEL)
        paths.append(p)
    return paths
