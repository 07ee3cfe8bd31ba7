"""Overlays that show what a run did: contour, matches and tracked key-points on each frame (capture), and a
skeleton drawn as lines (the projected BVH of ``motion_to_drawing``)."""
from __future__ import annotations

from typing import Optional

import numpy as np
import torch

from ..io.animation import to_uint8_frames

# distinct colours (tab10-like), one per key-point
PALETTE = np.array([[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189],
                    [140, 86, 75], [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207]],
                   dtype=np.uint8)


def composite_on(images, background=(255, 255, 255)) -> np.ndarray:
    """``(F, H, W, 3)`` uint8: RGBA frames composited on a plain background."""
    arr = to_uint8_frames(images)
    if arr.shape[-1] == 4:
        a = arr[..., 3:4].astype(np.float32) / 255.0
        arr = (arr[..., :3] * a + np.asarray(background, np.float32) * (1 - a) + 0.5).astype(np.uint8)
    return arr


def upscale_factor(height: int, width: int, min_side: int = 256) -> int:
    """Integer zoom that makes small sprites (the 96x128 Kenney frames) readable."""
    return max(1, int(np.ceil(min_side / max(1, min(height, width)))))


def _line(img, p0, p1, colour, alpha=1.0):
    from skimage.draw import line_aa
    h, w = img.shape[:2]
    rr, cc, val = line_aa(int(round(p0[1])), int(round(p0[0])), int(round(p1[1])), int(round(p1[0])))
    ok = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
    rr, cc, val = rr[ok], cc[ok], (val[ok] * alpha)[:, None]
    img[rr, cc] = (img[rr, cc] * (1 - val) + np.asarray(colour) * val).astype(np.uint8)


def _disk(img, centre, radius, colour):
    from skimage.draw import disk
    rr, cc = disk((centre[1], centre[0]), radius, shape=img.shape[:2])
    img[rr, cc] = colour


def capture_overlay(images, contours: torch.Tensor, keypoints: torch.Tensor,
                    confidence: Optional[torch.Tensor] = None, matches: Optional[torch.Tensor] = None,
                    min_confidence: float = 0.3, truth: Optional[torch.Tensor] = None) -> np.ndarray:
    """Draw each frame's contour, its matches to the next frame, and the key-points.

    Args:
        images: ``(F, C, H, W)`` frames in [0, 1].
        contours: ``(F, N, 2)``; matches: ``(F-1, N)`` indices into the next frame's contour (-1: outlier).
        keypoints: ``(F, K, 2)``; confidence ``(F, K)``: key-points below ``min_confidence`` get a red ring.
        truth: optional ``(F, K, 2)`` ground truth, drawn as small black crosses.

    Returns:
        ``(F, H*z, W*z, 3)`` uint8, ``z`` the zoom of :func:`upscale_factor`.
    """
    base = composite_on(images)
    F, H, W = base.shape[:3]
    z = upscale_factor(H, W)
    base = np.repeat(np.repeat(base, z, axis=1), z, axis=2)
    base = (base.astype(np.float32) * 0.55 + 255 * 0.45).astype(np.uint8)  # fade so the drawing reads
    C = contours.detach().cpu().numpy() * z + (z - 1) / 2.0
    P = keypoints.detach().cpu().numpy() * z + (z - 1) / 2.0
    T = truth.detach().cpu().numpy() * z + (z - 1) / 2.0 if truth is not None else None
    M = matches.detach().cpu().numpy() if matches is not None else None
    conf = confidence.detach().cpu().numpy() if confidence is not None else None
    r = max(4, 2 * z)  # key-point dots
    rt = max(2, r - 2)  # ground-truth crosses, smaller so the dots stay readable
    out = base.copy()
    for f in range(F):
        img = out[f]
        if M is not None and f < F - 1:
            for i, j in enumerate(M[f]):
                if j >= 0:
                    _line(img, C[f, i], C[f + 1, j], (70, 160, 230), 0.8)
        n = C.shape[1]
        for i in range(n):
            _line(img, C[f, i], C[f, (i + 1) % n], (60, 60, 60), 0.9)
        if T is not None:
            for p in T[f]:
                _line(img, p - rt, p + rt, (0, 0, 0))
                _line(img, p + [rt, -rt], p + [-rt, rt], (0, 0, 0))
        for k, p in enumerate(P[f]):
            if conf is not None and conf[f, k] < min_confidence:
                _disk(img, p, r + 2, (230, 30, 30))
            _disk(img, p, r, (255, 255, 255))
            _disk(img, p, r - 1, PALETTE[k % len(PALETTE)])
    return out


def skeleton_frames(points: torch.Tensor, parents, size: tuple, width: int, colours=None) -> torch.Tensor:
    """``(F, 3, H, W)`` white frames with the 2D skeleton ``points`` ``(F, J, 2)`` (pixels) drawn as lines
    between each joint and its parent (``parents`` ``(J,)``, -1 roots; NaN points skipped)."""
    from PIL import Image, ImageDraw

    H, W = size
    pts = points.numpy()
    out = np.empty((pts.shape[0], H, W, 3), dtype=np.uint8)
    for f in range(pts.shape[0]):
        img = Image.new("RGB", (W, H), (255, 255, 255))
        draw = ImageDraw.Draw(img)
        for j, p in enumerate(parents):
            if p < 0 or not (np.isfinite(pts[f, j]).all() and np.isfinite(pts[f, p]).all()):
                continue
            colour = (40, 40, 40) if colours is None else colours[j]
            draw.line([tuple(pts[f, p]), tuple(pts[f, j])], fill=colour, width=width)
        out[f] = np.asarray(img)
    return torch.from_numpy(out).permute(0, 3, 1, 2).to(torch.float32) / 255.0
