"""Debug overlay: the deformed mesh's edges and its handles drawn over rendered frames."""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from ..core.checks import as_tensor, batchify, check_shape
from ..core.errors import InputError


def draw_mesh_overlay(frames, vertices, faces, handles=None, *, edge_color: Sequence[float] = (0.1, 0.3, 0.9),
                      handle_color: Sequence[float] = (0.9, 0.1, 0.1), targets=None,
                      target_color: Sequence[float] = (0.1, 0.7, 0.2), radius: int = 3,
                      edge_opacity: float = 0.6) -> torch.Tensor:
    """Draw mesh edges (anti-aliasing-free 1 px lines) and handle dots over frames.

    Args:
        frames: ``(B, 3, H, W)`` float images in [0, 1].
        vertices: ``(B, V, 2)`` deformed vertices, in the frames' pixels.
        faces: ``(T, 3)`` int64.
        handles: optional ``(B, K, 2)`` handle positions on the mesh (dots of ``handle_color``).
        targets: optional ``(B, K, 2)`` wanted handle positions (small rings of ``target_color``).
        radius: handle dot radius in pixels.
        edge_opacity: blend factor of the edges over the frame.

    Returns:
        ``(B, 3, H, W)`` new frames.

    Convention: pixel coordinates, x right, y down, pixel ``(row i, column j)`` centred at ``(x=j, y=i)``.
    """
    from skimage.draw import circle_perimeter, disk
    img = as_tensor(frames, "frames", dtype=torch.float32)
    img, unbatched = batchify(img, 3)
    B, H, W = check_shape(img, "frames", ("B", 3, "H", "W")).values()
    v = as_tensor(vertices, "vertices", dtype=torch.float64)
    v, _ = batchify(v, 2)
    check_shape(v, "vertices", (B, "V", 2))
    f = as_tensor(faces, "faces").to(torch.int64)
    out = img.permute(0, 2, 3, 1).numpy().copy()
    e = torch.cat([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e = torch.unique(torch.sort(e, 1).values, dim=0).numpy()
    vn = v.numpy()
    ec = np.asarray(edge_color, dtype=np.float32)
    for b in range(B):
        p0, p1 = vn[b, e[:, 0]], vn[b, e[:, 1]]
        n = int(np.ceil(np.abs(p1 - p0).max())) + 1 if len(e) else 1
        t = np.linspace(0.0, 1.0, max(n, 2))
        # the longest edge sets the samples; short edges repeat pixels, which is harmless
        pts = np.rint(p0[:, None] + t[None, :, None] * (p1 - p0)[:, None]).reshape(-1, 2).astype(np.int64)
        ok = (pts[:, 0] >= 0) & (pts[:, 0] < W) & (pts[:, 1] >= 0) & (pts[:, 1] < H)
        hit = np.zeros(H * W, dtype=bool)  # each pixel blended once (a mask: sorting the samples was 90 % of the time)
        hit[pts[ok, 1] * W + pts[ok, 0]] = True
        px = out[b].reshape(H * W, 3)
        px[hit] = (1 - edge_opacity) * px[hit] + edge_opacity * ec
        for arr, color, ring in ((targets, target_color, True), (handles, handle_color, False)):
            if arr is None:
                continue
            hp = as_tensor(arr, "handles", dtype=torch.float64)
            hp, _ = batchify(hp, 2)
            if hp.shape[0] != B or hp.shape[-1] != 2:
                raise InputError(f"handles/targets: expected shape {B}xKx2, got {tuple(hp.shape)}")
            for x, y in hp[b].tolist():
                if ring:
                    rr, cc = circle_perimeter(int(round(y)), int(round(x)), radius + 2, shape=(H, W))
                else:
                    rr, cc = disk((y, x), radius, shape=(H, W))
                out[b, rr, cc] = np.asarray(color, dtype=np.float32)
    res = torch.from_numpy(out).permute(0, 3, 1, 2).contiguous()
    return res[0] if unbatched else res
