"""Handles: points of a 2D mesh that the user (or the captured motion) moves.

A handle is anywhere inside the mesh. Two forms are accepted everywhere:

* vertex handles, ``(K,)`` int64 vertex indices (key-points inserted as vertices by
  :func:`~torchretarget.mesh2d.triangulate.triangulate_silhouette` with ``points=``), the default
  of the pipeline, where ``handle_vertices`` in ``retarget.npz`` holds these indices;
* :class:`BarycentricHandles`: a triangle index and barycentric weights per handle, the handle's
  position being ``sum_j weights[k, j] * vertices[faces[triangles[k], j]]``.

Both reduce to a sparse ``(K, V)`` constraint matrix ``C`` with ``C @ vertices = positions``
(:func:`constraint_matrix`).
"""
from __future__ import annotations

from typing import NamedTuple, Optional, Sequence, Union

import numpy as np
import torch

from ..core.checks import as_tensor, check_finite, check_shape
from ..core.errors import InputError


class BarycentricHandles(NamedTuple):
    """Handles as barycentric points of mesh triangles.

    Attributes:
        triangles: ``(K,)`` int64 triangle index of each handle.
        weights: ``(K, 3)`` float barycentric weights (sum 1) on that triangle's three corners.
    """

    triangles: torch.Tensor
    weights: torch.Tensor


Handles = Union[torch.Tensor, BarycentricHandles]


def locate_points(vertices, faces, points, names: Optional[Sequence[str]] = None,
                  tolerance: float = 1e-6) -> BarycentricHandles:
    """Find the triangle and barycentric weights of each point.

    Args:
        vertices: ``(V, 2)`` mesh vertices.
        faces: ``(T, 3)`` int64.
        points: ``(K, 2)`` points to locate.
        names: optional K names used in error messages (e.g. key-point names).
        tolerance: how far outside a triangle (in barycentric units) still counts as inside.

    Returns:
        :class:`BarycentricHandles`.

    Convention: pixel coordinates, x right, y down.

    Raises:
        InputError: a point outside the mesh (the message names it).
    """
    v = as_tensor(vertices, "vertices", dtype=torch.float64)
    f = as_tensor(faces, "faces", dtype=torch.int64)
    p = as_tensor(points, "points", dtype=torch.float64)
    check_shape(v, "vertices", ("V", 2))
    check_shape(f, "faces", ("T", 3))
    check_shape(p, "points", ("K", 2))
    check_finite(p, "points")
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]  # (T, 2)
    e1, e2 = b - a, c - a
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]  # (T,)
    d = p[:, None, :] - a[None]  # (K, T, 2)
    wb = (d[..., 0] * e2[:, 1] - d[..., 1] * e2[:, 0]) / det
    wc = (e1[:, 0] * d[..., 1] - e1[:, 1] * d[..., 0]) / det
    wa = 1 - wb - wc
    w = torch.stack([wa, wb, wc], -1)  # (K, T, 3)
    worst = w.min(-1).values  # >= 0 inside
    best, tri = worst.max(-1)
    outside = best < -tolerance
    if bool(outside.any()):
        i = int(torch.nonzero(outside)[0])
        label = f"key-point {names[i]!r}" if names is not None else f"points[{i}]"
        raise InputError(f"{label}: expected inside the target shape's mesh, got {p[i].tolist()} (outside the "
                         "silhouette)")
    weights = w[torch.arange(len(p), device=w.device), tri].clamp_min(0)
    weights = weights / weights.sum(-1, keepdim=True)
    return BarycentricHandles(tri, weights)


def vertex_handles(vertices, points, names: Optional[Sequence[str]] = None, tolerance: float = 1e-6) -> torch.Tensor:
    """Indices of the vertices placed at ``points`` (after inserting them with ``triangulate_silhouette``).

    Args:
        vertices: ``(V, 2)``.
        points: ``(K, 2)``.
        names: optional K names for error messages.
        tolerance: largest distance (pixels) between a point and its vertex.

    Returns:
        ``(K,)`` int64 vertex indices.

    Raises:
        InputError: a point that is not a vertex of the mesh.
    """
    v = as_tensor(vertices, "vertices", dtype=torch.float64)
    p = as_tensor(points, "points", dtype=torch.float64)
    check_shape(v, "vertices", ("V", 2))
    check_shape(p, "points", ("K", 2))
    d = torch.cdist(p, v)
    dist, idx = d.min(1)
    bad = dist > tolerance
    if bool(bad.any()):
        i = int(torch.nonzero(bad)[0])
        label = f"key-point {names[i]!r}" if names is not None else f"points[{i}]"
        raise InputError(f"{label}: expected to be a mesh vertex (insert it with points=), nearest vertex is "
                         f"{float(dist[i]):.3g} px away")
    return idx


def as_barycentric(handles: Handles, faces: torch.Tensor, n_vertices: int) -> tuple:
    """``(vertex_index (K, 3) int64, weights (K, 3) float64)`` for either handle form (validated)."""
    if isinstance(handles, BarycentricHandles):
        tri = as_tensor(handles.triangles, "handles.triangles", dtype=torch.int64)
        w = as_tensor(handles.weights, "handles.weights", dtype=torch.float64)
        k = check_shape(tri, "handles.triangles", ("K",))["K"]
        check_shape(w, "handles.weights", (k, 3))
        check_finite(w, "handles.weights")
        if k and (int(tri.min()) < 0 or int(tri.max()) >= faces.shape[0]):
            raise InputError(f"handles.triangles: expected indices in [0, {faces.shape[0]}), got range "
                             f"[{int(tri.min())}, {int(tri.max())}]")
        if k and not torch.allclose(w.sum(-1), torch.ones(k, dtype=w.dtype, device=w.device), atol=1e-6):
            raise InputError("handles.weights: expected barycentric weights summing to 1 per handle")
        return faces[tri], w
    idx = as_tensor(handles, "handles", dtype=None)
    if idx.is_floating_point():
        raise InputError(f"handles: expected int vertex indices or BarycentricHandles, got {idx.dtype} values")
    idx = idx.to(torch.int64)
    check_shape(idx, "handles", ("K",))
    if idx.numel() and (int(idx.min()) < 0 or int(idx.max()) >= n_vertices):
        raise InputError(f"handles: expected vertex indices in [0, {n_vertices}), got range "
                         f"[{int(idx.min())}, {int(idx.max())}]")
    if idx.numel() != torch.unique(idx).numel():
        raise InputError("handles: expected distinct vertex indices, got repeats")
    w = torch.zeros(idx.numel(), 3, dtype=torch.float64, device=idx.device)
    w[:, 0] = 1.0
    return idx[:, None].expand(-1, 3).contiguous(), w


def constraint_matrix(handles: Handles, faces: torch.Tensor, n_vertices: int):
    """Sparse ``(K, V)`` scipy CSR matrix ``C`` with ``C @ vertices = handle positions``."""
    import scipy.sparse as sp
    idx, w = as_barycentric(handles, faces, n_vertices)
    k = idx.shape[0]
    rows = np.repeat(np.arange(k), 3)
    return sp.csr_matrix((w.numpy().ravel(), (rows, idx.numpy().ravel())), shape=(k, n_vertices))


def handle_positions(vertices: torch.Tensor, handles: Handles, faces: torch.Tensor) -> torch.Tensor:
    """Where the handles are on (batched) vertices.

    Args:
        vertices: ``(..., V, 2)``.
        handles: vertex indices ``(K,)`` or :class:`BarycentricHandles`.
        faces: ``(T, 3)``.

    Returns:
        ``(..., K, 2)``.
    """
    idx, w = as_barycentric(handles, faces, vertices.shape[-2])
    w = w.to(vertices.dtype)
    return (vertices[..., idx, :] * w[..., None]).sum(-2)
