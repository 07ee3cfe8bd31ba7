"""Outer contours of silhouettes: extraction, orientation, arc-length resampling.

Convention: contours are ``(B, N, 2)`` in ``(x, y)`` pixel coordinates, x right, y down, pixel
centres at integer coordinates. They are closed (point N-1 connects back to point 0, which is
not repeated) and run counter-clockwise AS SEEN ON SCREEN. Because y points down, the shoelace
signed area ``0.5 * sum(x_i * y_{i+1} - x_{i+1} * y_i)`` of such a contour is NEGATIVE
(:func:`signed_area`); its absolute value is the enclosed area in square pixels.
"""
from __future__ import annotations

from typing import Optional, Sequence, Union

import numpy as np
import torch

from ..core.checks import as_tensor, check_finite
from ..core.errors import InputError


def signed_area(points) -> torch.Tensor:
    """Shoelace signed area of closed polygons.

    Args:
        points: ``(B, N, 2)`` (or ``(N, 2)``) polygon vertices; the last connects to the first.

    Returns:
        ``(B,)`` (or a scalar) ``0.5 * sum(x_i y_{i+1} - x_{i+1} y_i)``.

    Convention: (x, y) pixels, y down: a polygon counter-clockwise as seen on screen has a
    NEGATIVE signed area (positive would mean clockwise on screen), the opposite of the y-up
    mathematical convention.

    Example:
        >>> square_ccw_on_screen = torch.tensor([[[0., 0.], [0., 1.], [1., 1.], [1., 0.]]])
        >>> signed_area(square_ccw_on_screen)
        tensor([-1.])
    """
    p = as_tensor(points, "points")
    unbatched = p.dim() == 2
    if unbatched:
        p = p[None]
    if p.dim() != 3 or p.shape[-1] != 2 or p.shape[1] < 1:
        raise InputError(f"points: expected shape BxNx2 (or Nx2), got {tuple(as_tensor(points, 'points').shape)}")
    if not p.is_floating_point():
        p = p.to(torch.float32)
    q = torch.roll(p, shifts=-1, dims=1)
    area = 0.5 * (p[..., 0] * q[..., 1] - q[..., 0] * p[..., 1]).sum(1)
    return area[0] if unbatched else area


def resample_closed(points: Union[torch.Tensor, np.ndarray, Sequence], n: int) -> torch.Tensor:
    """Resample closed polygons uniformly by arc length.

    Sample k of polygon b lies at arc length ``k * L_b / n`` from its first vertex (L_b the
    perimeter, the closing edge included), so point 0 is the first input vertex and the
    spacing along the polygon is exactly ``L_b / n``. Differentiable with respect to the points.

    Args:
        points: one polygon ``(M, 2)``, a batch ``(B, M, 2)``, or a list of B polygons
            ``(M_b, 2)`` of different lengths (tensors or arrays). A repeated closing vertex is
            harmless.
        n: number of output points per polygon (>= 1).

    Returns:
        ``(B, n, 2)`` (B = 1 for a single polygon), float64 if the input is float64, else float32.

    Convention: any 2D coordinates; the order (orientation) of the input is kept.

    Raises:
        InputError: bad shapes, non-finite values, n < 1, or a polygon of zero perimeter.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise InputError(f"n: expected an integer >= 1, got {n!r}")
    n = int(n)
    if isinstance(points, (list, tuple)):
        polys = [as_tensor(p, f"points[{i}]") for i, p in enumerate(points)]
        if not polys:
            raise InputError("points: expected at least one polygon, got an empty list")
    else:
        t = as_tensor(points, "points")
        polys = [t] if t.dim() == 2 else list(t) if t.dim() == 3 else [t]
    for i, p in enumerate(polys):
        if p.dim() != 2 or p.shape[-1] != 2 or p.shape[0] < 2:
            raise InputError(f"points[{i}]: expected shape Mx2 with M >= 2, got {tuple(p.shape)}")
        check_finite(p, f"points[{i}]")
    out_dtype = torch.float64 if any(p.dtype == torch.float64 for p in polys) else torch.float32
    m_max = max(p.shape[0] for p in polys)
    # pad each polygon to a common length by repeating its first vertex: the padded edges have zero
    # length, so one batched searchsorted handles polygons of different sizes
    closed = []
    for p in polys:
        p = p.to(torch.float64)
        pad = p[:1].expand(m_max + 1 - p.shape[0], 2)
        closed.append(torch.cat([p, pad], 0))
    v = torch.stack(closed)  # (B, M+1, 2), last vertex == first
    seg = v[:, 1:] - v[:, :-1]  # (B, M, 2)
    length = seg.norm(dim=-1)  # (B, M)
    cum = torch.cat([torch.zeros_like(length[:, :1]), length.cumsum(1)], 1)  # (B, M+1)
    total = cum[:, -1]
    if bool((total <= 0).any()):
        b = int(torch.nonzero(total <= 0)[0])
        raise InputError(f"points[{b}]: polygon has zero perimeter (all vertices coincide)")
    t = total[:, None] * (torch.arange(n, dtype=torch.float64) / n)[None]  # (B, n)
    idx = (torch.searchsorted(cum.contiguous(), t.contiguous(), right=True) - 1).clamp(0, seg.shape[1] - 1)
    seg_len = length.gather(1, idx)
    frac = ((t - cum.gather(1, idx)) / seg_len.clamp_min(1e-12)).clamp(0.0, 1.0)
    start = v[:, :-1].gather(1, idx[..., None].expand(-1, -1, 2))
    step = seg.gather(1, idx[..., None].expand(-1, -1, 2))
    return (start + frac[..., None] * step).to(out_dtype)


def _frame_name(names: Optional[Sequence[str]], i: int) -> str:
    return f"{names[i]!s}" if names is not None else f"{i}"


def _trace_single(crop: np.ndarray):
    """The compiled tracer's outer boundary when ``crop`` holds one 4-connected component (else None:
    ``find_contours`` then picks the contour enclosing the largest area, as before)."""
    from . import trace
    if not trace.available():
        return None
    if not trace.single_component(crop):
        return None
    return trace.trace_outer(crop)


def _find_outer(crop: np.ndarray, name: str) -> tuple:
    """``find_contours``' closed contour enclosing the largest area: ``(M, 2)`` (x, y) in ``crop``'s
    pixels and its count of boundary pixels."""
    from skimage import measure
    # pad so that silhouettes touching the border still give closed contours
    crop = np.pad(crop, 1).astype(np.float32)
    contours = measure.find_contours(crop, 0.5)
    best, best_area = None, -1.0
    for c in contours:
        if len(c) < 4 or not np.array_equal(c[0], c[-1]):
            continue
        x, y = c[:-1, 1], c[:-1, 0]
        area = abs(0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)))
        if area > best_area:  # the outer boundary encloses the most area (a hole's encloses less)
            best, best_area = c[:-1], area
    if best is None:
        raise InputError(f"frame {name}: no closed contour found in the mask")
    # boundary pixels of this contour: each marching-squares vertex sits midway between one
    # foreground and one background pixel; count the distinct foreground ones
    r_lo, c_lo = np.floor(best[:, 0]).astype(np.int64), np.floor(best[:, 1]).astype(np.int64)
    r_hi, c_hi = np.ceil(best[:, 0]).astype(np.int64), np.ceil(best[:, 1]).astype(np.int64)
    lo_fg = crop[r_lo, c_lo] > 0.5
    pr, pc = np.where(lo_fg, r_lo, r_hi), np.where(lo_fg, c_lo, c_hi)
    n_boundary = len(np.unique(pr * crop.shape[1] + pc))
    return np.stack([best[:, 1] - 1, best[:, 0] - 1], 1), n_boundary


def _outer_polygon(mask: np.ndarray, name: str, smooth_sigma: float) -> tuple:
    """The outer boundary polygon ``(M, 2)`` (x, y) of a bool mask, CCW on screen, and its pixel count."""
    rows = np.flatnonzero(mask.any(1))
    cols = np.flatnonzero(mask.any(0))
    if len(rows) == 0:
        raise InputError(f"frame {name}: mask is empty, no contour to extract")
    y0, x0 = rows[0], cols[0]
    crop = mask[y0:rows[-1] + 1, x0:cols[-1] + 1]
    traced = _trace_single(crop)
    if traced is not None:
        xy, n_boundary = traced
        xy = xy + np.array([x0, y0], dtype=np.float64)
    else:
        xy, n_boundary = _find_outer(crop, name)
        xy = xy + np.array([x0, y0], dtype=np.float64)
    if smooth_sigma > 0 and len(xy) >= 8:
        # the marching-squares polygon is a staircase of 1 and 0.71 px steps; a light circular Gaussian
        # along it gives steadier tangents and spacing, and moves the boundary by well under a pixel
        from scipy.ndimage import gaussian_filter1d
        xy = gaussian_filter1d(xy, float(smooth_sigma), axis=0, mode="wrap")
    x, y = xy[:, 0], xy[:, 1]
    if 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)) > 0:
        xy = xy[::-1]  # clockwise on screen -> counter-clockwise on screen (negative shoelace area)
    # deterministic start: the top-most vertex, then the left-most among those (a tolerance, as
    # smoothing leaves float noise along straight runs)
    top = np.flatnonzero(xy[:, 1] <= xy[:, 1].min() + 1e-3)
    start = int(top[np.argmin(xy[top, 0])])
    xy = np.roll(xy, -start, axis=0)
    return np.ascontiguousarray(xy), n_boundary


def outer_contours(masks, n_points: int = 150, names: Optional[Sequence[str]] = None,
                   smooth_sigma: float = 1.0) -> torch.Tensor:
    """The outer contour of each silhouette, resampled uniformly by arc length.

    The boundary is traced by marching squares (``skimage.measure.find_contours`` at level 0.5
    on the padded mask, so it runs midway between foreground and background pixel centres);
    the closed contour enclosing the largest area is the outer one. Its vertices are smoothed
    by a circular Gaussian of ``smooth_sigma`` vertices (about as many pixels), which removes the
    marching-squares staircase and moves the boundary by well under a pixel. It is oriented
    counter-clockwise as seen on screen (negative :func:`signed_area` in these y-down
    coordinates), started at its top-most then left-most vertex, and resampled to ``n_points``
    points equally spaced along it (:func:`resample_closed`).

    Args:
        masks: ``(F, H, W)`` bool silhouettes (or ``(H, W)`` for one).
        n_points: points per contour; at most the number of boundary pixels of each contour.
        names: F frame names used in error messages (default: the frame indices).
        smooth_sigma: Gaussian smoothing of the traced polygon, in vertices; 0 keeps it as traced.

    Returns:
        ``(F, n_points, 2)`` float32 (``(n_points, 2)`` for an ``(H, W)`` input).

    Convention: (x, y) pixel coordinates, x right, y down, pixel centres at integers; closed,
    counter-clockwise on screen; point 0 near the top-most, left-most boundary point.

    Raises:
        InputError: bad shapes or n_points; an empty mask; a frame whose contour has fewer
            boundary pixels than ``n_points`` (the frame and both counts are named).

    Example:
        >>> m = torch.zeros(1, 32, 32, dtype=torch.bool); m[0, 8:24, 8:24] = True
        >>> outer_contours(m, n_points=16).shape
        torch.Size([1, 16, 2])
    """
    m = as_tensor(masks, "masks")
    unbatched = m.dim() == 2
    if unbatched:
        m = m[None]
    if m.dim() != 3:
        raise InputError(f"masks: expected shape FxHxW (or HxW), got {tuple(as_tensor(masks, 'masks').shape)}")
    if m.shape[0] == 0:
        raise InputError("masks: expected at least one frame, got 0")
    if isinstance(n_points, bool) or not isinstance(n_points, (int, np.integer)) or n_points < 3:
        raise InputError(f"n_points: expected an integer >= 3, got {n_points!r}")
    if isinstance(smooth_sigma, bool) or not isinstance(smooth_sigma, (int, float)) or not smooth_sigma >= 0:
        raise InputError(f"smooth_sigma: expected a number >= 0, got {smooth_sigma!r}")
    if names is not None:
        names = list(names)
        if len(names) != m.shape[0]:
            raise InputError(f"names: expected {m.shape[0]} names (one per frame), got {len(names)}")
    m = m.detach().cpu()
    arr = m.numpy() if m.dtype == torch.bool else (m != 0).numpy()  # bool masks are read in place
    polys = []
    for i in range(arr.shape[0]):
        name = _frame_name(names, i)
        xy, n_boundary = _outer_polygon(arr[i], name, float(smooth_sigma))
        if n_points > n_boundary:
            raise InputError(f"frame {name}: n_points={n_points} contour points asked for, but the contour has only "
                             f"{n_boundary} boundary pixels; ask for at most {n_boundary}")
        polys.append(torch.from_numpy(xy))
    out = resample_closed(polys, int(n_points)).to(torch.float32)
    return out[0] if unbatched else out
