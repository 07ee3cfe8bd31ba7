"""How much a deformed 2D mesh departs from rigidity, batched over frames.

All functions take deformed vertices ``(B, V, 2)`` (B frames) against rest vertices ``(V, 2)`` with
shared faces ``(T, 3)``. A triangle's Jacobian ``J`` maps its rest edges onto its deformed edges;
``J`` is a rotation exactly when the triangle moved rigidly.

Convention: pixel coordinates, x right, y down.
"""
from __future__ import annotations

from typing import Optional

import torch

from ..core.checks import as_tensor, batchify, check_finite, check_shape
from ..core.errors import InputError
from ..mesh2d.handles import Handles, handle_positions


def _inputs(vertices, rest_vertices, faces):
    v = as_tensor(vertices, "vertices")
    if not v.is_floating_point():
        v = v.to(torch.float64)
    v, _ = batchify(v, 2)
    V = check_shape(v, "vertices", ("B", "V", 2))["V"]
    check_finite(v, "vertices")
    rest = as_tensor(rest_vertices, "rest_vertices", dtype=v.dtype)
    check_shape(rest, "rest_vertices", (V, 2))
    f = as_tensor(faces, "faces")
    if f.is_floating_point():
        raise InputError(f"faces: expected integer vertex indices, got {f.dtype}")
    f = f.to(torch.int64)
    check_shape(f, "faces", ("T", 3))
    return v, rest, f


def _edge_matrix(v: torch.Tensor, f: torch.Tensor) -> torch.Tensor:
    """``(..., T, 2, 2)`` with columns ``v1 - v0`` and ``v2 - v0``."""
    a = v[..., f[:, 0], :]
    return torch.stack([v[..., f[:, 1], :] - a, v[..., f[:, 2], :] - a], -1)


def jacobians(vertices, rest_vertices, faces) -> torch.Tensor:
    """Per-triangle Jacobians of the rest-to-deformed map.

    Args:
        vertices: ``(B, V, 2)`` or ``(V, 2)``.
        rest_vertices: ``(V, 2)``.
        faces: ``(T, 3)``.

    Returns:
        ``(B, T, 2, 2)`` with ``J @ (p_j - p_0) = v_j - v_0``.
    """
    v, rest, f = _inputs(vertices, rest_vertices, faces)
    return _edge_matrix(v, f) @ torch.linalg.inv(_edge_matrix(rest, f))[None]


def rest_areas(rest_vertices, faces) -> torch.Tensor:
    """``(T,)`` unsigned rest areas."""
    e = _edge_matrix(torch.as_tensor(rest_vertices), torch.as_tensor(faces, dtype=torch.int64))
    return 0.5 * torch.linalg.det(e).abs()


def nearest_rotation(J: torch.Tensor) -> torch.Tensor:
    """The rotation closest (Frobenius) to each 2x2 matrix: angle ``atan2(J10 - J01, J00 + J11)``."""
    th = torch.atan2(J[..., 1, 0] - J[..., 0, 1], J[..., 0, 0] + J[..., 1, 1])
    c, s = torch.cos(th), torch.sin(th)
    return torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)


def arap_energy(vertices, rest_vertices, faces, per_triangle: bool = False) -> torch.Tensor:
    """ARAP distortion: ``sum_t area_t * |J_t - R_t|_F^2`` with ``R_t`` the rotation nearest ``J_t``.

    Args:
        vertices: ``(B, V, 2)``.
        rest_vertices: ``(V, 2)``.
        faces: ``(T, 3)``.
        per_triangle: return the ``(B, T)`` terms instead of their sum.

    Returns:
        ``(B,)`` energy per frame (pixels squared); 0 for a rigid motion.
    """
    v, rest, f = _inputs(vertices, rest_vertices, faces)
    J = _edge_matrix(v, f) @ torch.linalg.inv(_edge_matrix(rest, f))[None]
    terms = rest_areas(rest, f)[None] * ((J - nearest_rotation(J)) ** 2).sum((-1, -2))
    return terms if per_triangle else terms.sum(-1)


def area_ratios(vertices, rest_vertices, faces) -> torch.Tensor:
    """``(B, T)`` signed deformed area over rest area (negative for a flipped triangle)."""
    v, rest, f = _inputs(vertices, rest_vertices, faces)
    return torch.linalg.det(_edge_matrix(v, f)) / torch.linalg.det(_edge_matrix(rest, f))[None]


def area_distortion(vertices, rest_vertices, faces) -> torch.Tensor:
    """``(B,)`` area-weighted mean of ``|deformed area / rest area - 1|`` (0 for area-preserving motions)."""
    v, rest, f = _inputs(vertices, rest_vertices, faces)
    r = area_ratios(v, rest, f)
    a = rest_areas(rest, f)
    return ((r - 1).abs() * a[None]).sum(-1) / a.sum()


def flipped_triangles(vertices, rest_vertices, faces) -> torch.Tensor:
    """``(B,)`` int64 number of triangles whose orientation flipped (or collapsed) relative to rest."""
    return (area_ratios(vertices, rest_vertices, faces) <= 0).sum(-1)


def handle_residuals(vertices, handles: Handles, faces, targets) -> torch.Tensor:
    """``(B, K)`` distance (pixels) between each handle on the deformed mesh and its target.

    Args:
        vertices: ``(B, V, 2)``.
        handles: ``(K,)`` vertex indices or BarycentricHandles.
        faces: ``(T, 3)``.
        targets: ``(B, K, 2)`` wanted handle positions.
    """
    v = as_tensor(vertices, "vertices")
    v, _ = batchify(v, 2)
    t = as_tensor(targets, "targets", dtype=v.dtype)
    t, _ = batchify(t, 2)
    K = t.shape[1]
    check_shape(t, "targets", (v.shape[0], K, 2))
    pos = handle_positions(v, handles, torch.as_tensor(faces, dtype=torch.int64))
    if pos.shape[-2] != K:
        raise InputError(f"targets: expected {pos.shape[-2]} handles, got {K}")
    return (pos - t).norm(dim=-1)


def temporal_jitter(vertices) -> torch.Tensor:
    """``(F - 2,)`` mean vertex acceleration ``|v[f+1] - 2 v[f] + v[f-1]|`` (pixels per frame squared).

    Smooth motion gives small values; frame-to-frame shaking large ones. Empty for fewer than 3 frames.
    """
    v = as_tensor(vertices, "vertices")
    check_shape(v, "vertices", ("F", "V", 2))
    if v.shape[0] < 3:
        return v.new_zeros(0)
    acc = v[2:] - 2 * v[1:-1] + v[:-2]
    return acc.norm(dim=-1).mean(-1)


def distortion_report(vertices, rest_vertices, faces, handles: Optional[Handles] = None, targets=None) -> dict:
    """Summary numbers of a deformed clip, for ``metrics.json``.

    Args:
        vertices: ``(F, V, 2)``; rest_vertices ``(V, 2)``; faces ``(T, 3)``.
        handles, targets: optionally the handles and their ``(F, K, 2)`` targets.

    Returns:
        dict with ``arap_energy`` (per-frame list), ``arap_energy_mean``, ``arap_energy_normalized_mean``
        (divided by the rest area: a dimensionless mean of ``|J - R|^2``), ``area_distortion_mean`` and
        ``_max``, ``flipped_triangles`` (per frame) and ``flipped_triangles_max``, ``jitter_mean``, and
        with handles ``handle_residual_max`` and ``handle_residual_mean`` (pixels).
    """
    v, rest, f = _inputs(vertices, rest_vertices, faces)
    e = arap_energy(v, rest, f)
    area = float(rest_areas(rest, f).sum())
    ad = area_distortion(v, rest, f)
    fl = flipped_triangles(v, rest, f)
    jit = temporal_jitter(v) if v.shape[0] >= 3 else v.new_zeros(0)
    out = {
        "arap_energy": e.tolist(),
        "arap_energy_mean": float(e.mean()),
        "arap_energy_normalized_mean": float(e.mean()) / area,
        "area_distortion_mean": float(ad.mean()),
        "area_distortion_max": float(ad.max()),
        "flipped_triangles": fl.tolist(),
        "flipped_triangles_max": int(fl.max()),
        "jitter_mean": float(jit.mean()) if jit.numel() else 0.0,
    }
    if handles is not None and targets is not None:
        r = handle_residuals(v, handles, f, targets)
        out["handle_residual_max"] = float(r.max())
        out["handle_residual_mean"] = float(r.mean())
    return out
