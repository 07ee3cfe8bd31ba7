"""The report's own pictures: the tracking confidence over time and low-confidence thumbnails.

They are small PNGs embedded in the page as ``data:`` URIs, so a report adds one file
(``report.html``) to the run folder; the run's own animations and plots stay where they are and are
linked relatively.
"""
from __future__ import annotations

import base64
import io
import pathlib
from typing import List, Optional, Sequence

import numpy as np


def png_data_uri(image: np.ndarray) -> str:
    """``data:image/png;base64,...`` of an ``(H, W, 3|4)`` uint8 image."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image)).save(buf, format="PNG", optimize=True)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def confidence_plot(confidence: np.ndarray, threshold: float, low: Sequence[int]) -> str:
    """The mean and the lowest key-point confidence per frame, the threshold, low frames shaded.

    Args:
        confidence: ``(F, K)`` in [0, 1].
        threshold: the tracker's ``min_confidence``.
        low: frame indices drawn shaded.
    """
    from matplotlib.figure import Figure  # no pyplot: no global state, no GUI backend

    fig = Figure(figsize=(8, 2.6), dpi=100)
    ax = fig.add_subplot(1, 1, 1)
    frames = np.arange(confidence.shape[0])
    for f in low:
        ax.axvspan(f - 0.5, f + 0.5, color="#f3c4c4", lw=0)
    ax.plot(frames, confidence.mean(axis=1), color="#1f5fa8", lw=1.8, label="mean over key-points")
    ax.plot(frames, confidence.min(axis=1), color="#c0392b", lw=1.2, label="lowest key-point")
    ax.axhline(threshold, color="#555555", ls="--", lw=1, label=f"min_confidence {threshold:g}")
    ax.set_xlim(-0.5, max(0.5, confidence.shape[0] - 0.5))
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("frame")
    ax.set_ylabel("confidence")
    ax.legend(loc="lower left", fontsize=8, frameon=False, ncol=3)
    fig.subplots_adjust(left=0.08, right=0.985, bottom=0.19, top=0.96)  # fixed: tight_layout draws twice
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def gif_thumbnails(gif: pathlib.Path, frames: Sequence[int], height: int = 120) -> List[Optional[str]]:
    """Frames of an animation (e.g. ``overlay.gif``: contour and key-points) as small PNG data URIs.

    A frame index the animation does not have gives None.
    """
    import imageio.v3 as iio
    from PIL import Image

    wanted = set(int(f) for f in frames)
    found = {}
    for i, frame in enumerate(iio.imiter(gif)):
        if i in wanted:
            img = Image.fromarray(np.asarray(frame)[..., :3])
            w = max(1, round(img.width * height / max(1, img.height)))
            found[i] = png_data_uri(np.asarray(img.resize((w, height), Image.LANCZOS)))
        if i >= max(wanted, default=-1):
            break
    return [found.get(int(f)) for f in frames]
