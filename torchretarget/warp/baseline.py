"""Wang and Li's baseline, as the cartoon paper compares: the source's TPS deformation applied directly.

For every frame, the thin-plate spline that maps the handles' rest positions onto their frame
positions warps every vertex of the target mesh. There is no notion of rigidity: limbs bend and
stretch with the spline, which is what the ARAP retargeting avoids.
"""
from __future__ import annotations

import torch

from ..core.checks import as_tensor, batchify, check_finite, check_shape
from ..core.errors import InputError


def tps_baseline(rest_vertices, rest_handles, handle_positions, regularization: float = 0.0) -> torch.Tensor:
    """Warp the rest mesh by the TPS that takes the rest handles to each frame's handle positions.

    Args:
        rest_vertices: ``(V, 2)`` target mesh at rest.
        rest_handles: ``(K, 2)`` handle positions on the rest mesh (K >= 3, not all collinear).
        handle_positions: ``(K, 2)`` or ``(B, K, 2)`` per-frame handle positions.
        regularization: TPS bending regulariser (0 interpolates the handles exactly).

    Returns:
        ``(V, 2)`` or ``(B, V, 2)`` warped vertices.

    Convention: pixel coordinates, x right, y down.
    """
    from .tps import fit_tps, tps_transform
    rest = as_tensor(rest_vertices, "rest_vertices")
    if not rest.is_floating_point():
        rest = rest.to(torch.float64)
    check_shape(rest, "rest_vertices", ("V", 2))
    src = as_tensor(rest_handles, "rest_handles", dtype=rest.dtype)
    K = check_shape(src, "rest_handles", ("K", 2))["K"]
    q = as_tensor(handle_positions, "handle_positions", dtype=rest.dtype)
    q, unbatched = batchify(q, 2)
    B = check_shape(q, "handle_positions", ("B", K, 2))["B"]
    check_finite(q, "handle_positions")
    if K < 3:
        raise InputError(f"rest_handles: a TPS needs at least 3 handles, got {K}")
    # centre and scale for conditioning: the TPS is equivariant to similarities
    c = src.mean(0)
    s = float((src - c).norm(dim=-1).max().clamp_min(1e-12))
    tps = fit_tps(((src - c) / s).expand(B, K, 2), (q - c) / s, regularization=regularization)
    out = tps_transform(tps, ((rest - c) / s).expand(B, -1, 2)) * s + c
    return out[0] if unbatched else out
