"""Triangle correspondence between a source and a target mesh, from a few marker pairs.

Sumner and Popovic (2004), section 5: the source reference is deformed onto the target reference
by minimising ``ws * E_smooth + wi * E_identity + wc * E_closest`` with the source marker vertices
held on their target markers, the closest-point weight ``wc`` raised over the iterations. Then
triangles are paired by centroid proximity with compatible normals (less than 90 degrees apart),
from target to source and from source to target. Target triangles without a partner are orphans.

Conventions: all positions are in the files' units; internally the source is first aligned to the
target by the similarity transform that best maps the source markers onto the target markers
(Umeyama), and both are scaled so that the target's bounding-box diagonal is 1, which makes
Sumner's weights (``ws = 1``, ``wi = 0.001``, ``wc`` from 1 to 5000) independent of the units.
"""
from __future__ import annotations

import dataclasses
from typing import Optional, Sequence

import numpy as np
import scipy.sparse as sp
import torch
from tqdm.auto import tqdm

from ..core import errors
from ..core.errors import InputError
from ._sparse import SPDFactor, selector
from .gradients import (_check_mesh, degenerate_faces, face_adjacency, face_normals, fourth_vertices,
                        gradient_operator, vertex_normals, weld_vertices)
from .markers import validate_markers


@dataclasses.dataclass
class Correspondence:
    """The result of :func:`correspond`.

    Attributes:
        pairs: ``(C, 2)`` int64 (source triangle, target triangle), each pair once.
        deformed_source: ``(Vs, 3)`` float32, the source reference deformed onto the target, in
            the target's units.
        orphans: ``(K,)`` int64 target triangles without a source partner.
        unmatched_source: ``(L,)`` int64 source triangles without a target partner.
        fit_distance: mean distance (target units) from the deformed source's vertices to the
            closest target vertex or centroid.
        scale: the similarity scale that maps source units to target units (from the markers).
        n_source_triangles, n_target_triangles: the sizes the pairs index.
        rotation: ``(3, 3)`` the similarity rotation from source to target axes (from the markers);
            deformation transfer turns the source's displacements by it.
    """

    pairs: torch.Tensor
    deformed_source: torch.Tensor
    orphans: torch.Tensor
    unmatched_source: torch.Tensor
    fit_distance: float
    scale: float
    n_source_triangles: int
    n_target_triangles: int
    rotation: torch.Tensor = dataclasses.field(default_factory=lambda: torch.eye(3, dtype=torch.float64))

    def summary(self) -> dict:
        return {"pairs": int(self.pairs.shape[0]), "orphans": int(self.orphans.numel()),
                "unmatched_source": int(self.unmatched_source.numel()), "fit_distance": float(self.fit_distance),
                "scale": float(self.scale)}


def identity_correspondence(vertices, faces) -> Correspondence:
    """The correspondence of a mesh with itself: triangle ``t`` pairs with ``t``.

    Args:
        vertices: ``(V, 3)`` reference vertices. faces: ``(T, 3)`` int64.
    """
    vertices, faces = _check_mesh(vertices, faces)
    nt = faces.shape[0]
    idx = torch.arange(nt)
    return Correspondence(pairs=torch.stack([idx, idx], 1), deformed_source=vertices.float().clone(),
                          orphans=torch.zeros(0, dtype=torch.int64), unmatched_source=torch.zeros(0, dtype=torch.int64),
                          fit_distance=0.0, scale=1.0, n_source_triangles=nt, n_target_triangles=nt)


def similarity_from_points(src: np.ndarray, dst: np.ndarray) -> tuple:
    """Umeyama's least-squares similarity ``dst ~ s R src + t``; returns ``(s, R (3,3), t (3,))``."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    u, sig, vt = np.linalg.svd(b.T @ a / len(src))
    d = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        d[-1] = -1.0  # a reflection is not a pose
    r = u @ np.diag(d) @ vt
    var = (a ** 2).sum() / len(src)
    s = float((sig * d).sum() / var) if var > 0 else 1.0
    return s, r, mu_d - s * r @ mu_s


def prepare_mesh(vertices: np.ndarray, faces: np.ndarray, name: str, weld_tolerance: float,
                 warn: bool = True) -> tuple:
    """Weld coincident vertices and find the triangles a gradient solve can use.

    Args:
        vertices: ``(V, 3)`` float64. faces: ``(T, 3)`` int64.
        name: the faces' argument name, for warnings.
        weld_tolerance: fraction of the bounding-box diagonal under which vertices are welded.

    Returns:
        ``(weld (V,), welded vertices (Vw, 3), welded faces (T, 3), usable (T,) bool)``: ``weld`` maps
        each vertex to its welded representative; ``usable`` is False for triangles that are
        degenerate after welding (zero area or a repeated vertex), which the solves skip.
    """
    diag = float(np.linalg.norm(vertices.max(0) - vertices.min(0))) or 1.0
    weld = weld_vertices(vertices, weld_tolerance * diag)
    rep = np.zeros(int(weld.max()) + 1, dtype=np.int64)
    rep[weld] = np.arange(len(weld))
    vw, fw = vertices[rep], weld[faces]
    usable = np.ones(len(faces), dtype=bool)
    bad = degenerate_faces(torch.from_numpy(vw), torch.from_numpy(fw)).numpy()
    usable[bad] = False
    if len(bad) and warn:
        errors.warn(f"{name}: {len(bad)} degenerate triangles (zero area or a repeated vertex), first at face "
                    f"{int(bad[0])} {faces[int(bad[0])].tolist()}: ignored by the solve (no partner, no gradient)")
    if usable.any() and warn:
        _, nonmanifold = face_adjacency(torch.from_numpy(fw[usable]))
        if nonmanifold:
            errors.warn(f"{name}: {nonmanifold} non-manifold edges (shared by more than two triangles); the "
                        "smoothness terms chain the triangles around each such edge")
    return weld, vw, fw, usable


def _closest_valid(points, normals, tree, cand_normals, n_cand, max_distance, k=8):
    """The nearest candidate within ``max_distance`` whose normal is less than 90 degrees from the point's,
    among the ``k`` nearest; returns ``(index (N,), found (N,) bool)``."""
    # the nearest candidate usually qualifies: one neighbour for all, k only for the rest (same answer)
    _, idx = tree.query(points, k=1, distance_upper_bound=max_distance)
    valid = idx < n_cand
    safe = np.where(valid, idx, 0)
    has = valid & (np.einsum("nc,nc->n", cand_normals[safe], normals) > 0.0)
    redo = np.nonzero(valid & ~has)[0]  # nothing within reach: k neighbours would not find any either
    if len(redo) and k > 1:
        _, idx_k = tree.query(points[redo], k=k, distance_upper_bound=max_distance)
        ok_k = idx_k < n_cand
        safe_k = np.where(ok_k, idx_k, 0)
        ok_k &= np.einsum("nkc,nc->nk", cand_normals[safe_k], normals[redo]) > 0.0
        has[redo] = ok_k.any(axis=1)
        safe[redo] = safe_k[np.arange(len(redo)), ok_k.argmax(axis=1)]
    return safe, has


def smoothness_term(gradient_op: sp.csr_matrix, adjacency: np.ndarray) -> sp.csr_matrix:
    """E_S, deformation smoothness (Sumner and Popovic eq. 11): ``E_S = ||K y||^2``, ``K`` returned.

    Args:
        gradient_op: ``(3T, N)`` :func:`~.gradients.gradient_operator` of the mesh (``N`` unknowns:
            vertices, then one fourth vertex per triangle).
        adjacency: ``(P, 2)`` triangles sharing an edge.

    Returns:
        ``(3P, N)``: rows ``Q_i^T - Q_j^T`` of each pair; ``y`` is ``(N, 3)`` (x, y and z columns alike).
    """
    nt = gradient_op.shape[0] // 3
    diff = selector(adjacency[:, 0], 3 * nt, 3) - selector(adjacency[:, 1], 3 * nt, 3)
    return (diff @ gradient_op).tocsr()


def identity_term(gradient_op: sp.csr_matrix) -> tuple:
    """E_I, deformation identity (eq. 12): ``E_I = ||K y - c||^2`` with every ``Q_t`` close to ``I``.

    Returns:
        ``(K (3T, N), c (3T, 3))``: ``K`` is the gradient operator, ``c`` stacked identities.
    """
    nt = gradient_op.shape[0] // 3
    return gradient_op, np.tile(np.eye(3), (nt, 1))


def closest_term(n_unknowns: int, rows: np.ndarray, points: np.ndarray) -> tuple:
    """E_C, closest points (eq. 13): ``E_C = ||K y - c||^2 = sum_i ||y[rows_i] - points_i||^2``.

    Also the whisper of an anchor towards the markers' alignment (same form, another weight).

    Returns:
        ``(K (R, N), c (R, 3))``.
    """
    rows = np.asarray(rows, dtype=np.int64)
    return selector(rows, n_unknowns), np.asarray(points, dtype=np.float64).reshape(len(rows), 3)


def _normal(k: sp.spmatrix, c: Optional[np.ndarray] = None) -> tuple:
    """``(K^T K, K^T c)``: the normal equations of ``||K y - c||^2``."""
    kt = k.T.tocsr()
    return (kt @ k).tocsr(), (None if c is None else kt @ c)


def deform_rounds(reference: np.ndarray, y: np.ndarray, faces: np.ndarray, fixed: np.ndarray, closest,
                  weights: Sequence[float], *, smoothness_weight: float, identity_weight: float,
                  anchor: float = 1e-8, progress: bool = False) -> tuple:
    """Sumner and Popovic's deformation of the source onto the target, one solve per closest-point weight.

    Each round minimises ``ws E_S + wi E_I + anchor E_A + wc E_C`` over the free unknowns (markers and
    unused vertices held at their values in ``y``), ``E_A`` pulling the vertices towards the
    reference (keeps pieces without markers determined in the markers-only round), ``E_C`` towards the
    closest points of the previous round's result. All rounds have one sparsity pattern, so the
    first factorisation's ordering and symbolic analysis serve them all (:mod:`._cholesky`).

    Args:
        reference: ``(V, 3)`` the source reference, aligned to the target: the gradients' reference.
        y: ``(V + T, 3)`` start: vertices (markers already on their targets) and fourth vertices.
        faces: ``(T, 3)`` the triangles the unknowns' fourth vertices belong to.
        fixed: ``(V + T,)`` bool, held unknowns.
        closest: ``closest(vertices (V, 3)) -> (rows (R,), points (R, 3))``, the vertices with a closest
            point and where it is.
        weights: ``wc`` per round (0: no E_C).
        smoothness_weight, identity_weight: ``ws``, ``wi``.

    Returns:
        ``(y (V + T, 3), last)``: the result and the last round's ``(rows, points)`` (None for wc = 0).
    """
    y = np.array(y, dtype=np.float64)
    nv, nt = y.shape[0] - faces.shape[0], faces.shape[0]
    n = nv + nt
    G = gradient_operator(torch.from_numpy(np.asarray(reference, dtype=np.float64)), torch.from_numpy(faces))
    adj, _ = face_adjacency(torch.from_numpy(faces))
    A_s, _ = _normal(smoothness_term(G, adj.numpy()))
    A_i, b_i = _normal(*identity_term(G))
    A_a, b_a = _normal(*closest_term(n, np.arange(nv), reference))
    A0 = (smoothness_weight * A_s + identity_weight * A_i + anchor * A_a).tocsr()
    b0 = identity_weight * b_i + anchor * b_a
    free = ~fixed
    # sliced once: E_C is diagonal, so it neither couples free and held unknowns nor changes the pattern
    A0ff, A0fx = A0[free][:, free].tocsr(), A0[free][:, fixed].tocsr()
    analysis, last = None, None
    for wc in tqdm(weights, desc="correspondence", disable=not progress, leave=False):
        Mff, b = A0ff, b0
        last = None
        if wc > 0:
            last = closest(y[:nv])
            A_c, b_c = _normal(*closest_term(n, *last))
            Mff, b = (Mff + wc * sp.diags(A_c.diagonal()[free])).tocsr(), b + wc * b_c
        rhs = b[free] - A0fx @ y[fixed]
        factor = SPDFactor(Mff, "correspondence", analysis)
        if analysis is None:
            analysis = factor.analysis()  # the rounds differ in diagonal values only
        y[free] = factor.solve(rhs)
    return y, last


def correspond(source_vertices, source_faces, target_vertices, target_faces, markers, *,
               smoothness_weight: float = 1.0, identity_weight: float = 0.001,
               closest_weights: Sequence[float] = (1.0, 10.0, 100.0, 1000.0, 5000.0),
               max_distance: float = 0.1, centroid_threshold: float = 0.05, weld_tolerance: float = 1e-6,
               marker_source: Optional[str] = None, progress: bool = False) -> Correspondence:
    """Deform the source reference onto the target and pair their triangles (Sumner and Popovic 2004).

    Args:
        source_vertices: ``(Vs, 3)`` source reference. source_faces: ``(Ts, 3)`` int64.
        target_vertices: ``(Vt, 3)`` target reference. target_faces: ``(Tt, 3)`` int64.
        markers: ``(M, 2)`` (source vertex, target vertex) pairs, 0-based, at least 3.
        smoothness_weight: ``ws``, adjacent source triangles deform alike.
        identity_weight: ``wi``, each source triangle stays close to its (aligned) shape.
        closest_weights: ``wc`` for each round; round 0 (markers only, ``wc = 0``) always runs first.
        max_distance: farthest closest point accepted, as a fraction of the target's bounding-box diagonal.
        centroid_threshold: farthest centroid distance of paired triangles, same units.
        weld_tolerance: vertices of either mesh closer than this fraction of its diagonal are welded for
            the solve (flat-shaded or multi-primitive meshes repeat vertices along every seam); 0 disables.
        marker_source: the markers' file, named in error messages.
        progress: show a progress bar.

    Returns:
        A :class:`Correspondence`.

    Degenerate triangles are skipped (a :class:`RetargetWarning` says how many): they get no partner.

    Raises:
        InputError: bad shapes, markers out of range or too few, a mesh without usable triangles.
    """
    sv, sf = _check_mesh(source_vertices, source_faces, "source_vertices", "source_faces")
    tv, tf = _check_mesh(target_vertices, target_faces, "target_vertices", "target_faces")
    markers = validate_markers(markers, sv.shape[0], tv.shape[0], source=marker_source)
    for name, val in (("max_distance", max_distance), ("centroid_threshold", centroid_threshold),
                      ("smoothness_weight", smoothness_weight)):
        if not val > 0:
            raise InputError(f"{name}: expected a positive number, got {val}")
    if identity_weight < 0 or any(w <= 0 for w in closest_weights):
        raise InputError(f"identity_weight and closest_weights: expected identity_weight >= 0 and positive closest "
                         f"weights, got {identity_weight} and {list(closest_weights)}")
    if weld_tolerance < 0:
        raise InputError(f"weld_tolerance: expected a value >= 0, got {weld_tolerance}")
    from scipy.spatial import cKDTree

    sv_np, tv_np = sv.double().numpy(), tv.double().numpy()
    sweld, sv_w, sf_w, s_ok = prepare_mesh(sv_np, sf.numpy(), "source_faces", weld_tolerance)
    tweld, tv_w, tf_w, t_ok = prepare_mesh(tv_np, tf.numpy(), "target_faces", weld_tolerance)
    for name, ok in (("source_faces", s_ok), ("target_faces", t_ok)):
        if not ok.any():
            raise InputError(f"{name}: every triangle is degenerate (zero area); nothing to correspond")
    m_np = markers.numpy()
    # similarity from the markers, then unit diagonal: the weights then mean the same for any units
    scale, rot, trans = similarity_from_points(sv_np[m_np[:, 0]], tv_np[m_np[:, 1]])
    centre = tv_np.mean(0)
    diag = float(np.linalg.norm(tv_np.max(0) - tv_np.min(0)))
    src = ((scale * sv_w @ rot.T + trans) - centre) / diag
    tgt = (tv_w - centre) / diag

    s_idx = np.nonzero(s_ok)[0]  # usable source triangles: the only ones with gradient unknowns
    sfu = sf_w[s_idx]
    tfu = tf_w[t_ok]
    nv, nt = src.shape[0], len(s_idx)
    src_t = torch.from_numpy(src)
    sfu_t = torch.from_numpy(sfu)
    fixed = np.zeros(nv + nt, dtype=bool)
    fixed[sweld[m_np[:, 0]]] = True
    used = np.zeros(nv, dtype=bool)
    used[sfu.ravel()] = True
    fixed[:nv] |= ~used  # vertices of skipped triangles only: nothing constrains them, keep them aligned
    y = np.concatenate([src, fourth_vertices(src_t, sfu_t).numpy()])
    y[sweld[m_np[:, 0]]] = (tv_np[m_np[:, 1]] - centre) / diag

    cand = np.concatenate([tgt, tgt[tfu].mean(axis=1)])
    tgt_t = torch.from_numpy(tgt)
    tfu_t = torch.from_numpy(tfu)
    cand_n = np.concatenate([vertex_normals(tgt_t, tfu_t).numpy(), face_normals(tgt_t, tfu_t).numpy()])
    tree = cKDTree(cand)

    def closest(x):
        idx, has = _closest_valid(x, vertex_normals(torch.from_numpy(x), sfu_t).numpy(), tree, cand_n, len(cand),
                                  max_distance)
        rows = np.nonzero(has & used)[0]
        return rows, cand[idx[rows]]

    y, _ = deform_rounds(src, y, sfu, fixed, closest, [0.0, *closest_weights], smoothness_weight=smoothness_weight,
                         identity_weight=identity_weight, progress=progress)
    deformed = y[:nv]
    fit = float(tree.query(deformed[used])[0].mean()) * diag

    # triangle pairs by centroid proximity with compatible normals, both directions (usable ones only)
    t_idx = np.nonzero(t_ok)[0]
    d_t = torch.from_numpy(deformed)
    sc, tc = deformed[sfu].mean(axis=1), tgt[tfu].mean(axis=1)
    sn, tn = face_normals(d_t, sfu_t).numpy(), face_normals(tgt_t, tfu_t).numpy()
    s_tree, t_tree = cKDTree(sc), cKDTree(tc)
    t_to_s, t_has = _closest_valid(tc, tn, s_tree, sn, nt, centroid_threshold, k=16)
    s_to_t, s_has = _closest_valid(sc, sn, t_tree, tn, len(t_idx), centroid_threshold, k=16)
    pairs = np.concatenate([np.stack([s_idx[t_to_s[t_has]], t_idx[t_has]], 1),
                            np.stack([s_idx[s_has], t_idx[s_to_t[s_has]]], 1)])
    n_key = max(int(sf.shape[0]), int(tf.shape[0]))  # (source, target) order kept: one int64 key each
    key = np.unique(pairs[:, 0].astype(np.int64) * n_key + pairs[:, 1])
    pairs = np.stack([key // n_key, key % n_key], axis=1)
    tf_np = tf.numpy()
    matched_t = np.zeros(tf_np.shape[0], dtype=bool)
    matched_t[pairs[:, 1]] = True
    matched_s = np.zeros(sf.shape[0], dtype=bool)
    matched_s[pairs[:, 0]] = True
    deformed_units = deformed[sweld] * diag + centre
    nt = int(sf.shape[0])
    return Correspondence(pairs=torch.from_numpy(pairs), deformed_source=torch.from_numpy(deformed_units).float(),
                          orphans=torch.from_numpy(np.nonzero(~matched_t)[0].astype(np.int64)),
                          unmatched_source=torch.from_numpy(np.nonzero(~matched_s)[0].astype(np.int64)),
                          fit_distance=fit, scale=float(scale), n_source_triangles=nt,
                          n_target_triangles=int(tf_np.shape[0]), rotation=torch.from_numpy(rot))
