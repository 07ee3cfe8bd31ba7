"""Per-triangle deformation gradients with Sumner and Popovic's fourth vertex.

A triangle ``(v1, v2, v3)`` gets a fourth vertex off its plane,
``v4 = v1 + (v2 - v1) x (v3 - v1) / sqrt(|(v2 - v1) x (v3 - v1)|)``, so that its frame
``V = [v2 - v1, v3 - v1, v4 - v1]`` is invertible and scales like the triangle. The deformation
gradient from a reference to a deformed triangle is ``Q = V_def V_ref^-1`` (3x3, acting on column
vectors), the affine part of the map between them.

When the deformed vertices are unknowns, ``Q^T = V_ref^-T D [v1 v2 v3 v4]^T`` is linear in the four
vertices (``D`` takes differences), so one sparse operator maps all vertices (and fourth vertices)
to all transforms: :func:`gradient_operator`. It is built once per reference mesh and shared by the
x, y and z coordinates, which decouple.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import torch

from ..core.checks import as_tensor, check_finite, check_shape
from ..core.errors import InputError


def _check_mesh(vertices, faces, vname: str = "vertices", fname: str = "faces", batched: bool = False):
    vertices = as_tensor(vertices, vname)
    faces = as_tensor(faces, fname)
    if not vertices.is_floating_point():
        vertices = vertices.double()
    shape = ("F", "V", 3) if batched else ("V", 3)
    nv = check_shape(vertices, vname, shape)["V"]
    check_shape(faces, fname, ("T", 3))
    check_finite(vertices, vname)
    if faces.is_floating_point():
        raise InputError(f"{fname}: expected integer vertex indices, got dtype {faces.dtype}")
    faces = faces.long()
    if faces.shape[0] == 0:
        raise InputError(f"{fname}: expected at least one triangle, got none")
    if int(faces.min()) < 0 or int(faces.max()) >= nv:
        raise InputError(f"{fname}: expected vertex indices in 0..{nv - 1}, got {int(faces.min())}..{int(faces.max())}")
    return vertices, faces


def triangle_frames(vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Each triangle's edge frame ``[v2 - v1, v3 - v1, v4 - v1]`` as matrix columns.

    Args:
        vertices: ``(..., V, 3)`` positions (any leading batch dimensions, e.g. frames).
        faces: ``(T, 3)`` int64 vertex indices.

    Returns:
        ``(..., T, 3, 3)`` frames; column ``k`` is the ``k``-th edge vector.
    """
    vertices = as_tensor(vertices, "vertices")
    if vertices.dim() < 2 or vertices.shape[-1] != 3:
        raise InputError(f"vertices: expected shape (..., V, 3), got {tuple(vertices.shape)}")
    _, faces = _check_mesh(vertices.reshape(-1, vertices.shape[-2], 3)[0], faces)
    return _frames(vertices, faces)


def _frames(vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    v1, v2, v3 = (vertices[..., faces[:, k], :] for k in range(3))
    e1, e2 = v2 - v1, v3 - v1
    n = torch.linalg.cross(e1, e2, dim=-1)
    # sqrt(|n|) keeps the fourth edge as long as a typical edge, so the frame is well scaled
    e3 = n / torch.sqrt(torch.linalg.norm(n, dim=-1, keepdim=True)).clamp_min(1e-300)
    return torch.stack([e1, e2, e3], dim=-1)


def fourth_vertices(vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Sumner and Popovic's fourth vertex of every triangle, ``(..., T, 3)``."""
    vertices = as_tensor(vertices, "vertices")
    faces = as_tensor(faces, "faces").long()
    return vertices[..., faces[:, 0], :] + _frames(vertices, faces)[..., :, 2]


def degenerate_faces(vertices, faces, rel_area: float = 1e-12) -> torch.Tensor:
    """Indices of triangles whose area is below ``rel_area`` times the squared bounding-box diagonal.

    Args:
        vertices: ``(V, 3)``. faces: ``(T, 3)``.

    Returns:
        ``(K,)`` int64 indices of degenerate (zero-area or repeated-vertex) triangles.
    """
    vertices, faces = _check_mesh(vertices, faces)
    v = vertices.double()
    diag2 = float(((v.max(0).values - v.min(0).values) ** 2).sum())
    e1 = v[faces[:, 1]] - v[faces[:, 0]]
    e2 = v[faces[:, 2]] - v[faces[:, 0]]
    area = 0.5 * torch.linalg.norm(torch.linalg.cross(e1, e2, dim=-1), dim=-1)
    repeated = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    return torch.nonzero((area <= rel_area * max(diag2, 1e-300)) | repeated).flatten()


def deformation_gradients(reference, deformed, faces) -> torch.Tensor:
    """Deformation gradients ``Q = V_def V_ref^-1`` of every triangle, for a batch of poses.

    Args:
        reference: ``(V, 3)`` reference vertices.
        deformed: ``(F, V, 3)`` or ``(V, 3)`` deformed vertices, same vertex order.
        faces: ``(T, 3)`` int64.

    Returns:
        ``(F, T, 3, 3)`` (or ``(T, 3, 3)`` for unbatched ``deformed``) in float64; ``Q @ (p - v1)``
        maps a reference offset onto the deformed triangle.

    Raises:
        InputError: bad shapes, or degenerate reference triangles (their frame cannot be inverted).
    """
    reference, faces = _check_mesh(reference, faces, "reference")
    deformed = as_tensor(deformed, "deformed")
    unbatched = deformed.dim() == 2
    if unbatched:
        deformed = deformed.unsqueeze(0)
    check_shape(deformed, "deformed", (None, reference.shape[0], 3))
    check_finite(deformed, "deformed")
    bad = degenerate_faces(reference, faces)
    if bad.numel():
        raise InputError(f"reference: {bad.numel()} degenerate triangles (zero area), first at face {int(bad[0])}; "
                         "remove them before computing deformation gradients")
    ref_inv = torch.linalg.inv(_frames(reference.double(), faces))
    q = _frames(deformed.double(), faces) @ ref_inv
    return q[0] if unbatched else q


def gradient_operator(reference, faces) -> sp.csr_matrix:
    """The sparse operator from vertices and fourth vertices to transposed deformation gradients.

    The unknowns are ``y = [x_0 .. x_{V-1}, v4_0 .. v4_{T-1}]`` (one coordinate column each for x, y
    and z: the operator is the same for all three). Rows ``3t .. 3t+2`` of ``G @ y`` (a ``(3T, 3)``
    result for ``y`` of shape ``(V + T, 3)``) are ``Q_t^T``, the transposed gradient of triangle
    ``t`` from ``reference`` to the configuration ``y``.

    Args:
        reference: ``(V, 3)`` reference vertices (non-degenerate triangles).
        faces: ``(T, 3)`` int64.

    Returns:
        ``G``, a ``(3T, V + T)`` float64 CSR matrix; ``G @ [reference; fourth_vertices(reference)]``
        stacks identity matrices.
    """
    reference, faces = _check_mesh(reference, faces, "reference")
    bad = degenerate_faces(reference, faces)
    if bad.numel():
        raise InputError(f"reference: {bad.numel()} degenerate triangles (zero area), first at face {int(bad[0])}")
    nv, nt = reference.shape[0], faces.shape[0]
    inv_t = torch.linalg.inv(_frames(reference.double(), faces)).transpose(-1, -2).numpy()  # V^-T, (T,3,3)
    # Q^T = V^-T [e1; e2; e3] with e_k = p_{k+1} - p_1: coefficient of p1 is -(sum of columns), of p_{k+1} column k
    coef = np.concatenate([-inv_t.sum(axis=2, keepdims=True), inv_t], axis=2)  # (T, 3 rows, 4 points)
    f = faces.numpy()
    cols = np.concatenate([f, (nv + np.arange(nt))[:, None]], axis=1)  # (T, 4)
    rows = 3 * np.arange(nt)[:, None, None] + np.arange(3)[None, :, None]  # (T, 3, 1)
    rows = np.broadcast_to(rows, (nt, 3, 4))
    cols = np.broadcast_to(cols[:, None, :], (nt, 3, 4))
    return sp.csr_matrix((coef.ravel(), (rows.ravel(), cols.ravel())), shape=(3 * nt, nv + nt))


def face_adjacency(faces) -> tuple[torch.Tensor, int]:
    """Pairs of triangles that share an edge, and the number of non-manifold edges.

    Args:
        faces: ``(T, 3)`` int64.

    Returns:
        ``(P, 2)`` int64 pairs ``(i, j)``, ``i != j``, each once; edges shared by more than two
        triangles chain their triangles (``a-b``, ``b-c``) and are counted as non-manifold.
    """
    f = as_tensor(faces, "faces").long().numpy()
    nt = f.shape[0]
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]], axis=0)
    edges.sort(axis=1)
    owner = np.tile(np.arange(nt), 3)
    key = edges[:, 0].astype(np.int64) * (int(f.max()) + 1) + edges[:, 1]
    order = np.argsort(key, kind="stable")
    key, owner = key[order], owner[order]
    same = key[1:] == key[:-1]
    pairs = np.stack([owner[:-1][same], owner[1:][same]], axis=1)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    counts = np.diff(np.flatnonzero(np.concatenate([[True], ~same, [True]])))  # key is sorted: run lengths
    pairs = unique_pairs(pairs, nt)
    return torch.from_numpy(pairs), int((counts > 2).sum())


def unique_pairs(pairs: np.ndarray, n: int) -> np.ndarray:
    """``(P, 2)`` unordered pairs of indices below ``n``, each once, sorted (``np.unique(axis=0)`` of the
    sorted rows, through one int64 key: several times faster)."""
    if len(pairs) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    p = np.sort(np.asarray(pairs, dtype=np.int64), axis=1)
    key = np.unique(p[:, 0] * n + p[:, 1])
    return np.stack([key // n, key % n], axis=1)


def vertex_components(n_vertices: int, faces) -> tuple[int, torch.Tensor]:
    """Connected components of a mesh by shared vertices.

    Returns:
        The number of components and ``(V,)`` int64 labels (isolated vertices get their own).
    """
    import scipy.sparse.csgraph as csgraph

    f = as_tensor(faces, "faces").long().numpy()
    a = sp.coo_matrix((np.ones(f.size), (f.ravel(), np.roll(f, 1, axis=1).ravel())), shape=(n_vertices, n_vertices))
    n, labels = csgraph.connected_components(a, directed=False)
    return int(n), torch.from_numpy(labels.astype(np.int64))


def face_normals(vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Unit normals ``(..., T, 3)`` (right-hand rule over the face's vertex order)."""
    v1, v2, v3 = (vertices[..., faces[:, k], :] for k in range(3))
    n = torch.linalg.cross(v2 - v1, v3 - v1, dim=-1)
    return n / torch.linalg.norm(n, dim=-1, keepdim=True).clamp_min(1e-300)


def vertex_normals(vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Area-weighted unit vertex normals ``(V, 3)``."""
    v1, v2, v3 = (vertices[faces[:, k]] for k in range(3))
    n = torch.linalg.cross(v2 - v1, v3 - v1, dim=-1)
    out = torch.zeros_like(vertices)
    for k in range(3):
        out.index_add_(0, faces[:, k], n)
    return out / torch.linalg.norm(out, dim=-1, keepdim=True).clamp_min(1e-300)


def edges_np(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Transposed frames ``V^T`` for one pose in numpy float64, ``(T, 3, 3)``: rows ``e1, e2, e3``.

    The per-frame fast path (one preallocated array, no stacking or transposing).
    """
    out = np.empty((faces.shape[0], 3, 3))
    v1 = vertices[faces[:, 0]]
    e1 = np.subtract(vertices[faces[:, 1]], v1, out=out[:, 0, :])
    e2 = np.subtract(vertices[faces[:, 2]], v1, out=out[:, 1, :])
    n = out[:, 2, :]
    n[:, 0] = e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1]
    n[:, 1] = e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2]
    n[:, 2] = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    n /= np.maximum(np.sqrt(np.sqrt(np.einsum("ij,ij->i", n, n))), 1e-300)[:, None]
    return out


def frames_np(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """:func:`triangle_frames` for one pose in numpy float64, ``(T, 3, 3)`` (edges as columns)."""
    return edges_np(vertices, faces).transpose(0, 2, 1)


def weld_vertices(vertices: np.ndarray, tolerance: float) -> np.ndarray:
    """``(V,)`` index of each vertex's welded representative (0..Vw-1, in first-seen order)."""
    n = len(vertices)
    if tolerance <= 0 or n < 2:
        return np.arange(n)
    import scipy.sparse.csgraph as csgraph
    from scipy.spatial import cKDTree

    pairs = cKDTree(vertices).query_pairs(tolerance, output_type="ndarray")
    if len(pairs) == 0:
        return np.arange(n)
    g = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = csgraph.connected_components(g, directed=False)
    # renumber in order of first appearance so an unwelded mesh keeps its numbering
    _, first = np.unique(labels, return_index=True)
    order = np.argsort(first)
    remap = np.empty(len(order), dtype=np.int64)
    remap[order] = np.arange(len(order))
    return remap[labels]
