"""Points against silhouettes: inside tests, projection onto the silhouette, distances.

Convention: points are ``(F, K, 2)`` in ``(x, y)`` pixel coordinates, x right, y down, pixel
centres at integer coordinates; a point belongs to the pixel it rounds to (nearest pixel
centre), and points outside the image are outside every silhouette.
"""
from __future__ import annotations

from typing import Tuple

import torch

from ..core.checks import as_tensor, check_finite
from ..core.errors import InputError


def _prepare(masks, points) -> Tuple[torch.Tensor, torch.Tensor, bool]:
    m = as_tensor(masks, "masks")
    p = as_tensor(points, "points")
    if not p.is_floating_point():
        p = p.to(torch.float32)
    unbatched = p.dim() == 2
    if unbatched:
        p = p[None]
    if p.dim() != 3 or p.shape[-1] != 2:
        raise InputError(f"points: expected shape FxKx2 (or Kx2), got {tuple(as_tensor(points, 'points').shape)}")
    check_finite(p, "points")
    shared = m.dim() == 2
    if shared:
        m = m[None]  # one mask for every frame: kept (1, H, W), never copied F times
    if m.dim() != 3:
        raise InputError(f"masks: expected shape FxHxW (or HxW), got {tuple(m.shape)}")
    if not shared and m.shape[0] != p.shape[0]:
        raise InputError(f"masks: expected {p.shape[0]} masks (one per frame of points {tuple(p.shape)}), "
                         f"got {m.shape[0]}")
    m = m.detach().cpu()
    return (m if m.dtype == torch.bool else m != 0), p, unbatched  # bool masks are not copied


def _pixel_lookup(m: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """``m`` at the pixels ``p`` rounds to; False outside the image.  (F, K) bool."""
    f, h, w = m.shape
    ij = torch.floor(p.detach().cpu().to(torch.float64) + 0.5).to(torch.int64)  # round half up
    x, y = ij[..., 0], ij[..., 1]
    valid = (x >= 0) & (x < w) & (y >= 0) & (y < h)
    lin = (y.clamp(0, h - 1) * w + x.clamp(0, w - 1))
    if f == 1:  # shared mask (or one frame)
        return valid & m.reshape(-1)[lin]
    return valid & m.reshape(f, h * w).gather(1, lin)


def inside(masks, points) -> torch.Tensor:
    """Whether points lie on their silhouette.

    Args:
        masks: ``(F, H, W)`` bool, or one ``(H, W)`` mask shared by every frame.
        points: ``(F, K, 2)`` (or ``(K, 2)`` with an ``(H, W)`` mask).

    Returns:
        ``(F, K)`` bool (``(K,)`` for ``(K, 2)`` points): the pixel nearest to the point is
        foreground. Points outside the image are outside.

    Convention: (x, y) pixels, x right, y down, pixel centres at integers.
    """
    m, p, unbatched = _prepare(masks, points)
    out = _pixel_lookup(m, p)
    return out[0] if unbatched else out


def _nearest_pixels(m: torch.Tensor, p: torch.Tensor, where: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
    """For the points flagged in ``where``, the nearest foreground pixel centre and its distance."""
    nearest = p.detach().cpu().to(torch.float64).clone()
    dist = torch.zeros(p.shape[:2], dtype=torch.float64)
    # the nearest foreground pixel to a point off the silhouette is always a boundary pixel (one
    # with a 4-neighbour outside or on the image edge), so searching those alone is exact and cheap
    interior = m.clone()
    interior[:, 1:] &= m[:, :-1]
    interior[:, :-1] &= m[:, 1:]
    interior[:, :, 1:] &= m[:, :, :-1]
    interior[:, :, :-1] &= m[:, :, 1:]
    interior[:, 0] = False
    interior[:, -1] = False
    interior[:, :, 0] = False
    interior[:, :, -1] = False
    boundary = m & ~interior
    for i in torch.nonzero(where.any(1)).flatten().tolist():
        yx = torch.nonzero(boundary[i if boundary.shape[0] > 1 else 0])
        if len(yx) == 0:
            raise InputError(f"masks[{i}]: silhouette is empty, points cannot be projected onto it")
        cand = yx.flip(1).to(torch.float64)  # (P, 2) as (x, y)
        q = nearest[i, where[i]]  # (k, 2)
        d = torch.cdist(q, cand)  # (k, P)
        dmin, j = d.min(1)
        nearest[i, where[i]] = cand[j]
        dist[i, where[i]] = dmin
    return nearest, dist


def project_inside(masks, points) -> torch.Tensor:
    """Move points that are off their silhouette to the nearest silhouette pixel.

    Points already inside (see :func:`inside`) are returned unchanged; the others move to the
    centre of the foreground pixel nearest to them (exact Euclidean nearest, from the sub-pixel
    position), so that the result is inside.

    Args:
        masks: ``(F, H, W)`` bool, or one ``(H, W)`` mask shared by every frame.
        points: ``(F, K, 2)`` (or ``(K, 2)``).

    Returns:
        ``(F, K, 2)`` (or ``(K, 2)``), the dtype of ``points``.

    Convention: (x, y) pixels, x right, y down, pixel centres at integers.

    Raises:
        InputError: bad shapes, non-finite points, or an empty mask for a frame with points outside.
    """
    m, p, unbatched = _prepare(masks, points)
    outside = ~_pixel_lookup(m, p)
    if not bool(outside.any()):
        out = p.clone()
    else:
        nearest, _ = _nearest_pixels(m, p, outside)
        out = torch.where(outside[..., None], nearest.to(p.dtype).to(p.device), p)
    return out[0] if unbatched else out


def distance_to_silhouette(masks, points) -> torch.Tensor:
    """Distance in pixels from each point to its silhouette (0 inside).

    Args:
        masks: ``(F, H, W)`` bool, or one ``(H, W)`` mask shared by every frame.
        points: ``(F, K, 2)`` (or ``(K, 2)``).

    Returns:
        ``(F, K)`` float32 (``(K,)``): 0 for points inside (see :func:`inside`), else the
        Euclidean distance to the nearest foreground pixel centre.

    Convention: (x, y) pixels, x right, y down, pixel centres at integers.

    Raises:
        InputError: bad shapes, non-finite points, or an empty mask for a frame with points outside.
    """
    m, p, unbatched = _prepare(masks, points)
    outside = ~_pixel_lookup(m, p)
    dist = torch.zeros(p.shape[:2], dtype=torch.float64)
    if bool(outside.any()):
        _, dist = _nearest_pixels(m, p, outside)
    dist = dist.to(torch.float32)
    return dist[0] if unbatched else dist


def nearest_on_contour(points: torch.Tensor, contours: torch.Tensor) -> torch.Tensor:
    """The nearest point of each closed polyline to each point, searched on the two segments at the
    polyline's nearest vertex (the nearest point itself for points near a finely sampled contour, like a
    warped contour near its target; far points may find a nearer segment elsewhere).

    Args:
        points: ``(B, N, 2)``.
        contours: ``(B, M, 2)`` closed polylines (the last vertex joins the first).

    Returns:
        ``(B, N, 2)`` in the dtype of ``points``.
    """
    a = contours.to(points.dtype)
    M = a.shape[1]
    j = torch.cdist(points, a).argmin(2)  # (B, N) nearest vertex
    best, best_d = None, None
    for k in (j - 1) % M, j:  # the segment ending at the vertex and the one starting there
        p0 = torch.gather(a, 1, k[..., None].expand(-1, -1, 2))
        p1 = torch.gather(a, 1, ((k + 1) % M)[..., None].expand(-1, -1, 2))
        ab = p1 - p0
        t = (((points - p0) * ab).sum(-1) / ab.square().sum(-1).clamp_min(1e-12)).clamp(0, 1)
        foot = p0 + t[..., None] * ab
        d = (points - foot).square().sum(-1)
        if best is None:
            best, best_d = foot, d
        else:
            best = torch.where((d < best_d)[..., None], foot, best)
    return best
