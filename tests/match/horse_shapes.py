"""Shapes the matching tests share: scikit-image's horse contour and a smooth bend."""
from __future__ import annotations

import numpy as np
import torch


def horse_contour(n: int = 150, dtype=torch.float32) -> torch.Tensor:
    """``(1, n, 2)``: the outer contour of scikit-image's horse (the False pixels), counter-clockwise on
    screen, resampled uniformly by arc length."""
    from skimage import data, measure

    mask = ~data.horse()
    c = max(measure.find_contours(np.pad(mask.astype(float), 1), 0.5), key=len)[:, ::-1] - 1.0
    if np.allclose(c[0], c[-1]):
        c = c[:-1]
    closed = np.vstack([c, c[:1]])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    t = np.linspace(0.0, s[-1], n, endpoint=False)
    pts = np.stack([np.interp(t, s, closed[:, 0]), np.interp(t, s, closed[:, 1])], 1)
    x, y = pts[:, 0], pts[:, 1]
    if 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0:  # y down: counter-clockwise is negative
        pts = pts[::-1].copy()
    return torch.tensor(pts, dtype=dtype)[None]


def bend(p: torch.Tensor, k: float) -> torch.Tensor:
    """Rotate each point about the centroid by an angle growing linearly with x: a smooth bend."""
    c = p.mean(1, keepdim=True)
    q = p - c
    a = k * q[..., 0]
    return torch.stack([q[..., 0] * torch.cos(a) - q[..., 1] * torch.sin(a),
                        q[..., 0] * torch.sin(a) + q[..., 1] * torch.cos(a)], -1) + c
