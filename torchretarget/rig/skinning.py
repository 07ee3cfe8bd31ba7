"""Linear blend skinning, batched.

Convention: vertices ``(B, V, 3)`` in file units; transforms ``(B, G, 3, 4)`` map rest (bind)
positions to posed world positions, column vectors.
"""
from __future__ import annotations

import torch

from ..core.checks import check_shape
from ..core.errors import InputError


def linear_blend_skinning(rest_vertices: torch.Tensor, weights: torch.Tensor, transforms: torch.Tensor) -> torch.Tensor:
    """Blend per-influence affine transforms by vertex weights and apply them to the rest vertices.

    ``v_i = (sum_g w_ig M_g) [v_i; 1]``. Weights are used as given (the rig normalises them once
    when it is built); a row of zeros sends its vertex to the origin.

    Args:
        rest_vertices: ``(V, 3)`` or ``(B, V, 3)`` bind-pose positions (morphs already added).
        weights: ``(V, G)`` dense skin weights.
        transforms: ``(B, G, 3, 4)`` affine transforms ``[A | t]`` (posed world times inverse bind).

    Returns:
        ``(B, V, 3)`` posed vertices.

    Convention: column vectors, file units.
    """
    if rest_vertices.dim() == 2:
        rest_vertices = rest_vertices[None]
    b = transforms.shape[0]
    dims = check_shape(rest_vertices, "rest_vertices", (None, "V", 3))
    check_shape(weights, "weights", (dims["V"], "G"))
    check_shape(transforms, "transforms", (b, weights.shape[1], 3, 4))
    if rest_vertices.shape[0] not in (1, b):
        raise InputError(f"rest_vertices: expected batch 1 or {b}, got {rest_vertices.shape[0]}")
    return _lbs(rest_vertices, weights, transforms)


def _lbs(rest: torch.Tensor, weights: torch.Tensor, transforms: torch.Tensor) -> torch.Tensor:
    b, g = transforms.shape[:2]
    # one (V, G) x (G, 12) product per batch element: cheaper than gathering K matrices per vertex
    blended = (weights @ transforms.reshape(b, g, 12)).reshape(b, -1, 3, 4)
    # elementwise product and sum: faster than V tiny (3, 3) @ (3, 1) matmuls
    return (blended[..., :3] * rest[..., None, :]).sum(-1) + blended[..., 3]
