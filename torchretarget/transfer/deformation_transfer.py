"""Deformation transfer with multi-component terms and temporal coherence (thesis eq. 3.3).

The target's vertices of frame ``f`` minimise

``w1 E1 + w2 E2 + w3 E3 + w4 E4 + w5 * alpha * E5 + w6 * (1 - alpha) * E6``

* E1: each target triangle's deformation gradient ``Q_t`` equals the source gradient ``S_s`` of
  each corresponding source triangle (Sumner and Popovic 2004).
* E2: an orphan target triangle (no partner) has the gradient of the triangles sharing a vertex.
* E3: vertex pairs that are close across two components keep their offset, turned by the source
  transforms around them (Zhou et al. 2010); rows are divided by the mean edge length ``h`` so
  that ``w3`` weighs like the gradient terms.
* E4: components that no source triangle corresponds to keep their Laplacian coordinates
  (uniform Laplacian, divided by ``h``), turned by the rotation of the nearest E3 pair: their
  reference shape, carried by E3.
* E5: each triangle's gradient stays close to the previous frame's (the thesis's temporal term);
  E6 (issue 6, keyframe refinement) the same towards the next frame. Both act on components with
  correspondence; the neighbour's gradients are measured from its vertices (with the normal-based
  fourth vertex), so a keyframe given as a mesh works as well as a solved frame.

Unknowns are the target's vertices and one fourth vertex per triangle of the components with
correspondence. The system matrix depends on the frame only through the total temporal weight
``w5*alpha + w6*(1-alpha)`` (0 for the first frame), so it is factored once per distinct weight
and cached: frames are back-substitutions. The fourth vertices of triangles outside E2 are
eliminated beforehand (Schur complement on a diagonal block), so the factor has about as many
unknowns as the mesh has vertices instead of vertices plus triangles.

Translation (the gradients do not see it): vertices are grouped into rigidly linked groups
(mesh connectivity plus E3 pairs); each group is solved with one vertex held, then shifted so that
its centroid moves like the source points it was matched to (the mean displacement of the nearest
deformed-source vertices of its vertices, turned and scaled by the markers' similarity). With
E5/E6 that centroid is blended with the neighbouring frames' centroids by the same weights
(``(w1 c_source + w5 c_prev) / (w1 + w5)``), so translation is smoothed like the gradients. A group
that nothing relates to the source moves with the mean displacement of the whole target.

Target connectivity: vertices closer than ``weld_tolerance`` (fraction of the bounding-box
diagonal) are welded for the solve (UV or primitive seams of one surface move together) and
unwelded on output, so the output has the input's vertex count and order.
"""
from __future__ import annotations

import dataclasses
from typing import Dict, Optional, Sequence

import numpy as np
import scipy.sparse as sp
import torch
from tqdm.auto import tqdm

from ..core.checks import as_tensor, check_finite, check_shape
from ..core import errors
from ..core.errors import InputError
from ._sparse import SPDFactor, selector
from .correspondence import Correspondence, _normal, correspond, prepare_mesh, smoothness_term
from .gradients import (_check_mesh, _frames, degenerate_faces, edges_np, frames_np, gradient_operator,
                        unique_pairs, vertex_components)


@dataclasses.dataclass(frozen=True)
class TransferWeights:
    """Weights of equation (3.3)/(3.10); the thesis's defaults (``w5 = w1``; ``w6 = 1`` from issue 6)."""

    w1: float = 1.0
    w2: float = 1.0
    w3: float = 2.0
    w4: float = 1.0
    w5: float = 1.0
    w6: float = 1.0

    def check(self) -> None:
        for k, v in dataclasses.asdict(self).items():
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise InputError(f"{k}: expected a finite weight >= 0, got {v!r}")
        if self.w1 <= 0:
            raise InputError(f"w1: expected a positive weight (E1 carries the source's motion), got {self.w1}")


def _block_diag(blocks: np.ndarray) -> sp.csr_matrix:
    """A sparse block-diagonal matrix from ``(N, 3, 3)`` blocks."""
    n = blocks.shape[0]
    rows = np.broadcast_to((3 * np.arange(n))[:, None, None] + np.arange(3)[None, :, None], (n, 3, 3))
    cols = np.broadcast_to((3 * np.arange(n))[:, None, None] + np.arange(3)[None, None, :], (n, 3, 3))
    return sp.csr_matrix((blocks.ravel(), (rows.ravel(), cols.ravel())), shape=(3 * n, 3 * n))


def correspondence_term(gradient_op: sp.csr_matrix, target_rows: np.ndarray, source_triangles: np.ndarray,
                        n_source: int) -> tuple:
    """E1 (Sumner and Popovic's E_D): ``E1 = ||K y - P s||^2``, one block of rows per pair.

    Args:
        gradient_op: ``(3Ta, N)`` the target's :func:`~.gradients.gradient_operator` (its rows' triangles).
        target_rows: ``(C,)`` each pair's target triangle, as a row block of ``gradient_op``.
        source_triangles: ``(C,)`` each pair's source triangle.
        n_source: source triangle count.

    Returns:
        ``(K (3C, N), P (3C, 3Ts))``: ``K y`` stacks the target gradients ``Q_t^T`` of the pairs, ``P s``
        the partners' source gradients ``S^T`` from the stacked ``s`` ``(3Ts, 3)``.
    """
    na = gradient_op.shape[0] // 3
    k = (selector(target_rows, 3 * na, 3) @ gradient_op).tocsr()
    return k, selector(source_triangles, 3 * n_source, 3)


def temporal_term(gradient_op: sp.csr_matrix) -> sp.csr_matrix:
    """E5 (and E6): ``||K y - q||^2`` with ``q`` the neighbouring frame's stacked gradients ``Q^T``; ``K`` is
    the gradient operator itself (every triangle with unknowns towards its own earlier gradient)."""
    return gradient_op


class _Solver:
    """Factor and right-hand-side operators for one total temporal weight."""

    def __init__(self, factor: SPDFactor, rhs_op: sp.csr_matrix, rhs_const: np.ndarray):
        self.factor, self.rhs_op, self.rhs_const = factor, rhs_op, rhs_const


class DeformationTransfer:
    """Transfer source poses onto a target mesh: built (and factored) once, then one solve per frame.

    Args:
        source_reference: ``(Vs, 3)`` source rest pose. source_faces: ``(Ts, 3)`` int64.
        target_reference: ``(Vt, 3)`` target rest pose. target_faces: ``(Tt, 3)`` int64.
        correspondence: a :class:`Correspondence` (from :func:`correspond`, or
            :func:`identity_correspondence` when source and target are one mesh).
        weights: :class:`TransferWeights` (``w1..w6``).
        weld_tolerance: weld target vertices closer than this fraction of the bounding-box diagonal
            for the solve (0 disables).
        proximity: E3 pairs join vertices of different components closer than this fraction of
            the bounding-box diagonal.
        warn: emit :class:`RetargetWarning` for components without correspondence.

    Example:
        >>> dt = DeformationTransfer(src_ref, src_faces, tgt_ref, tgt_faces, corr)   # doctest: +SKIP
        >>> poses = dt.transfer(src_poses)                                           # (F, Vt, 3)
    """

    def __init__(self, source_reference, source_faces, target_reference, target_faces,
                 correspondence: Correspondence, weights: TransferWeights = TransferWeights(), *,
                 weld_tolerance: float = 1e-6, proximity: float = 0.01, warn: bool = True):
        sv, sf = _check_mesh(source_reference, source_faces, "source_reference", "source_faces")
        tv, tf = _check_mesh(target_reference, target_faces, "target_reference", "target_faces")
        if not isinstance(correspondence, Correspondence):
            raise InputError(f"correspondence: expected a Correspondence, got {type(correspondence).__name__}")
        weights.check()
        if weld_tolerance < 0 or proximity < 0:
            raise InputError(f"weld_tolerance and proximity: expected >= 0, got {weld_tolerance} and {proximity}")
        pairs = correspondence.pairs.long()
        if pairs.dim() != 2 or pairs.shape[1] != 2 or pairs.shape[0] == 0:
            raise InputError(f"correspondence.pairs: expected shape Cx2 with C > 0, got {tuple(pairs.shape)}")
        if int(pairs[:, 0].min()) < 0 or int(pairs[:, 0].max()) >= sf.shape[0] or \
                int(pairs[:, 1].min()) < 0 or int(pairs[:, 1].max()) >= tf.shape[0]:
            raise InputError(f"correspondence.pairs: expected source triangles in 0..{sf.shape[0] - 1} and target "
                             f"triangles in 0..{tf.shape[0] - 1}; was it computed for other meshes?")
        if tuple(correspondence.deformed_source.shape) != tuple(sv.shape):
            raise InputError(f"correspondence.deformed_source: expected shape {tuple(sv.shape)}, got "
                             f"{tuple(correspondence.deformed_source.shape)}")
        self.weights = weights
        self.source_reference = sv.double()
        self.source_faces = sf
        self.target_reference = tv.double()
        self.target_faces = tf
        self.correspondence = correspondence
        self.warnings: list = []
        src_frames = _frames(self.source_reference, sf)
        self._src_ref_frames_np = src_frames.numpy().copy()
        self._source_ok = torch.ones(sf.shape[0], dtype=torch.bool)
        self._source_ok[degenerate_faces(sv, sf)] = False
        src_frames[~self._source_ok] = torch.eye(3, dtype=src_frames.dtype)  # never used: no pairs there
        self._src_frames_inv = torch.linalg.inv(src_frames)
        self._src_frames_inv_np = self._src_frames_inv.numpy()
        self._source_faces_np = sf.numpy()
        self._build(weld_tolerance, proximity, warn)
        self._solvers: Dict[float, _Solver] = {}

    # ------------------------------------------------------------------ construction
    def _build(self, weld_tolerance: float, proximity: float, warn: bool) -> None:
        w = self.weights
        tv = self.target_reference.numpy()
        diag = float(np.linalg.norm(tv.max(0) - tv.min(0))) or 1.0
        # correspond() already warned about non-manifold edges; here only what the solve does differently
        weld, tvw, tf_w, t_ok = prepare_mesh(tv, self.target_faces.numpy(), "target_faces", weld_tolerance, False)
        if not t_ok.all():
            msg = (f"target_faces: {int((~t_ok).sum())} degenerate triangles (first: face {int(np.argmin(t_ok))}) are "
                   "left out of the solve; their vertices follow their neighbours")
            self.warnings.append(msg)
            if warn:
                errors.warn(msg)
        nvw = tvw.shape[0]
        tf_w_t = torch.from_numpy(tf_w)
        self._weld, self._nvw = weld, nvw
        nt = tf_w.shape[0]
        edges = np.concatenate([tf_w[:, [0, 1]], tf_w[:, [1, 2]], tf_w[:, [2, 0]]])
        h = float(np.linalg.norm(tvw[edges[:, 0]] - tvw[edges[:, 1]], axis=1).mean())
        self._h = h

        ncomp, comp = vertex_components(nvw, tf_w_t)
        comp = comp.numpy()
        tri_comp = comp[tf_w[:, 0]]
        pairs = self.correspondence.pairs.numpy()
        usable = self._source_ok.numpy()[pairs[:, 0]] & t_ok[pairs[:, 1]]
        if not usable.all():
            msg = (f"correspondence: {int((~usable).sum())} pairs involve degenerate triangles and are ignored")
            self.warnings.append(msg)
            if warn:
                errors.warn(msg)
        pairs = pairs[usable]
        if len(pairs) == 0:
            raise InputError("correspondence.pairs: no pair joins two non-degenerate triangles")
        self._pairs = pairs
        matched = np.zeros(nt, dtype=bool)
        matched[pairs[:, 1]] = True
        comp_matched = np.zeros(ncomp, dtype=bool)
        comp_matched[tri_comp[matched]] = True
        active = comp_matched[tri_comp] & t_ok  # triangles with gradient unknowns (components with correspondence)
        act_tris = np.nonzero(active)[0]
        act_index = -np.ones(nt, dtype=np.int64)
        act_index[act_tris] = np.arange(len(act_tris))
        na = len(act_tris)
        n = nvw + na
        self._n, self._na, self._act_tris = n, na, act_tris
        G = gradient_operator(torch.from_numpy(tvw), torch.from_numpy(tf_w[act_tris])) if na else \
            sp.csr_matrix((0, n))
        self._faces_act = tf_w[act_tris]
        self._ref_inv_act = np.linalg.inv(frames_np(tvw, self._faces_act))

        # E1: one block of rows per (source, target) pair
        E1, sel_s = correspondence_term(G, act_index[pairs[:, 1]], pairs[:, 0], self.source_faces.shape[0])
        A1 = (E1.T @ E1).tocsr()
        B1 = (E1.T @ sel_s).tocsr()

        # E2: orphans follow the triangles that share a vertex with them
        orphans = np.nonzero(active & ~matched)[0]
        inc = sp.csr_matrix((np.ones(3 * nt), (np.repeat(np.arange(nt), 3), tf_w.ravel())), shape=(nt, nvw))
        if len(orphans):
            nb = (inc[orphans] @ inc.T).tocoo()
            e2 = np.stack([orphans[nb.row], nb.col], 1)
            e2 = e2[(e2[:, 0] != e2[:, 1]) & active[e2[:, 1]]]
            e2 = unique_pairs(e2, nt)
        else:
            e2 = np.zeros((0, 2), dtype=np.int64)
        if len(e2):
            A2, _ = _normal(smoothness_term(G, act_index[e2]))  # E_S of the correspondence, on orphans
        else:
            A2 = sp.csr_matrix((n, n))
        in_e2 = np.zeros(nt, dtype=bool)
        in_e2[e2.ravel()] = True

        # E3: proximity pairs between components
        e3 = np.zeros((0, 2), dtype=np.int64)
        if ncomp > 1 and proximity > 0:
            from scipy.spatial import cKDTree
            k = min(8, nvw)
            dist, idx = cKDTree(tvw).query(tvw, k=k, distance_upper_bound=proximity * diag)
            src_i = np.repeat(np.arange(nvw), k).reshape(nvw, k)
            ok = (idx < nvw)
            ok[ok] = comp[idx[ok]] != comp[src_i[ok]]
            e3 = unique_pairs(np.stack([src_i[ok], idx[ok]], 1), nvw)
        self._e3 = e3
        if len(e3):
            K3 = sp.csr_matrix((np.concatenate([np.full(len(e3), 1 / h), np.full(len(e3), -1 / h)]),
                                (np.tile(np.arange(len(e3)), 2), np.concatenate([e3[:, 0], e3[:, 1]]))),
                               shape=(len(e3), n))
            A3 = (K3.T @ K3).tocsr()
            B3 = K3.T.tocsr()
            self._e3_ref_offset = (tvw[e3[:, 0]] - tvw[e3[:, 1]]) / h
            # each pair turns with the mean source transform of the matched triangles around its ends
            tri_w = inc[:, :].T.tocsr()  # vertex -> incident triangles
            tri_w = tri_w @ sp.diags(matched.astype(float))
            ends = tri_w[e3[:, 0]] + tri_w[e3[:, 1]]
            sums = np.asarray(ends.sum(axis=1)).ravel()
            self._e3_has = sums > 0
            self._e3_avg = (sp.diags(1.0 / np.maximum(sums, 1)) @ ends).tocsr()  # (P, Tt)
        else:
            A3, B3 = sp.csr_matrix((n, n)), sp.csr_matrix((n, 0))

        # E4: Laplacian coordinates on components without correspondence
        covered = np.zeros(nvw, dtype=bool)
        covered[tf_w[active].ravel()] = True
        # Laplacian rows: components without correspondence, and vertices only degenerate triangles touch
        lap_rows = np.nonzero(~comp_matched[comp] | (comp_matched[comp] & ~covered))[0]
        self._lap_pair = np.zeros(0, dtype=np.int64)
        if len(lap_rows):
            adj = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(nvw, nvw))
            adj = ((adj + adj.T) > 0).astype(float).tocsr()
            deg = np.asarray(adj.sum(axis=1)).ravel()
            L = (sp.eye(nvw) - sp.diags(1.0 / np.maximum(deg, 1)) @ adj).tocsr()[lap_rows] / h
            K4 = sp.hstack([L, sp.csr_matrix((len(lap_rows), na))]).tocsr()
            A4 = (K4.T @ K4).tocsr()
            B4 = K4.T.tocsr()
            self._lap_delta = L @ tvw  # reference Laplacian coordinates (divided by h)
            # each Laplacian vertex turns with the nearest E3 pair of its component (-1: none, stays)
            self._lap_pair = -np.ones(len(lap_rows), dtype=np.int64)
            if len(e3):
                from scipy.spatial import cKDTree
                for c in np.unique(comp[lap_rows]):
                    rows_c = np.nonzero(comp[lap_rows] == c)[0]
                    ends = np.concatenate([np.nonzero(comp[e3[:, 0]] == c)[0], np.nonzero(comp[e3[:, 1]] == c)[0]])
                    if len(ends) == 0:
                        continue
                    end_v = np.where(comp[e3[ends, 0]] == c, e3[ends, 0], e3[ends, 1])
                    self._lap_pair[rows_c] = ends[cKDTree(tvw[end_v]).query(tvw[lap_rows[rows_c]])[1]]
        else:
            A4, B4 = sp.csr_matrix((n, n)), sp.csr_matrix((n, 0))
            self._lap_delta = np.zeros((0, 3))

        A5 = _normal(temporal_term(G))[0] if na else sp.csr_matrix((n, n))
        self._A_static = (w.w1 * A1 + w.w2 * A2 + w.w3 * A3 + w.w4 * A4).tocsr()
        self._A5 = A5
        # one operator for every per-frame input:
        # [S^T rows (3Ts) | temporal Q^T rows (3Ta) | E3 offsets (P) | E4 Laplacian coordinates (L)]
        # Q^T = V_ref^-T V^T: folding V_ref^-T into the operator leaves the raw edge frames as inputs,
        # so a frame costs no per-triangle matrix products
        R_s = _block_diag(self._src_frames_inv_np.transpose(0, 2, 1))
        R_t = _block_diag(self._ref_inv_act.transpose(0, 2, 1))
        self._B = sp.hstack([w.w1 * (B1 @ R_s), (G.T @ R_t).tocsr() if na else sp.csr_matrix((n, 0)), w.w3 * B3,
                             w.w4 * B4]).tocsr()
        self._b4 = np.zeros((n, 3))

        # groups: mesh connectivity plus E3 pairs; one held vertex each, shifted afterwards
        gl = sp.coo_matrix((np.ones(len(edges) + len(e3)),
                            (np.concatenate([edges[:, 0], e3[:, 0]]), np.concatenate([edges[:, 1], e3[:, 1]]))),
                           shape=(nvw, nvw))
        import scipy.sparse.csgraph as csgraph
        ngroups, group = csgraph.connected_components(gl, directed=False)
        self._group, self._ngroups = group, ngroups
        _, pin = np.unique(group, return_index=True)
        self._pin = pin
        self._y_pin = tvw[pin]

        # what each group's centroid follows: mean displacement of the deformed source's nearest vertices
        from scipy.spatial import cKDTree
        nearest = cKDTree(self.correspondence.deformed_source.double().numpy()).query(tvw)[1]
        nvs = self.source_reference.shape[0]
        g_related = np.zeros(ngroups, dtype=bool)
        g_related[group[comp_matched[comp]]] = True
        follow_rows = np.where(g_related[group], group, ngroups)  # unrelated groups use the global mean
        rows = np.concatenate([follow_rows, np.full(nvw, ngroups)])
        cols = np.concatenate([nearest, nearest])
        W = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(ngroups + 1, nvs))
        W = sp.diags(1.0 / np.maximum(np.asarray(W.sum(axis=1)).ravel(), 1)) @ W
        self._follow = W.tocsr()
        self._group_of_follow = np.where(g_related, np.arange(ngroups), ngroups)
        self._group_ref_centroid = np.stack([np.bincount(group, tvw[:, c], ngroups) for c in range(3)], 1) / \
            np.bincount(group, minlength=ngroups)[:, None]
        self._sim = float(self.correspondence.scale) * self.correspondence.rotation.double().numpy()

        free = np.ones(n, dtype=bool)
        free[pin] = False
        elim = np.zeros(n, dtype=bool)
        elim[nvw:] = ~in_e2[act_tris]  # fourth vertices only E1/E5 touch: a diagonal block
        self._keep = free & ~elim
        self._elim = elim
        self._free = free

        # say what was done with components nothing corresponds to (one line per kind, not per component)
        carried, alone = [], []
        for c in np.nonzero(~comp_matched)[0]:
            (carried if g_related[group[np.nonzero(comp == c)[0][0]]] else alone).append(int(c))
        tri_count = np.bincount(tri_comp, minlength=ncomp)

        def _names(cs):
            head = ", ".join(f"{c} ({tri_count[c]} triangles)" for c in cs[:5])
            return head + (f" and {len(cs) - 5} more" if len(cs) > 5 else "")
        news = []
        if carried:
            news.append(f"target components {_names(carried)} have no corresponding source triangle: they keep "
                        "their reference shape (E4) and follow their neighbours through E3 proximity pairs")
        if alone:
            news.append(f"target components {_names(alone)} are related to nothing (no correspondence, no component "
                        f"within proximity={proximity}): they keep their reference shape and move with the mean "
                        "displacement of the target")
        self.warnings.extend(news)
        for msg in news if warn else []:
            errors.warn(msg)
        self.stats = {"target_components": int(ncomp), "welded_vertices": int(len(weld) - nvw),
                      "orphans": int(len(orphans)), "e2_pairs": int(len(e2)), "e3_pairs": int(len(e3)),
                      "laplacian_vertices": int(len(lap_rows)), "unknowns": int(n),
                      "factored_unknowns": int(self._keep.sum())}

    def system(self, temporal_weight: float) -> tuple:
        """The full system over the free unknowns, before any elimination (for checks and benchmarks).

        Returns:
            ``(A, rhs_op, rhs_const)``: the SPD matrix ``A`` over the free unknowns (vertices not held
            and all fourth vertices) and the right-hand side ``rhs_op @ inputs + rhs_const`` (see
            :meth:`frame_inputs`).
        """
        A = (self._A_static + temporal_weight * self._A5).tocsr()
        f = self._free
        Aff = A[f][:, f].tocsr()
        const = self._b4[f] - A[f][:, ~f] @ self._y_pin
        return Aff, self._B[f].tocsr(), const

    def _solver(self, temporal_weight: float) -> _Solver:
        key = round(float(temporal_weight), 12)
        if key not in self._solvers:
            A, op, const = self.system(temporal_weight)
            f = self._free
            k, e = self._keep[f], self._elim[f]
            Akk, Ake, Aee = A[k][:, k], A[k][:, e], A[e][:, e]
            d = Aee.diagonal()
            Dinv = sp.diags(1.0 / d)
            T = Ake @ Dinv  # Schur: (Akk - Ake D^-1 Aek) yk = bk - Ake D^-1 be
            S = (Akk - T @ A[e][:, k]).tocsc()
            factor = SPDFactor(S, "deformation transfer")
            rhs_op = (op[k] - T @ op[e]).tocsr()
            rhs_const = const[k] - T @ const[e]
            self._solvers[key] = _Solver(factor, rhs_op, rhs_const)
        return self._solvers[key]

    # ------------------------------------------------------------------ per frame
    def source_gradients(self, source_poses) -> torch.Tensor:
        """Source deformation gradients ``(F, Ts, 3, 3)`` (float64) from the reference to each pose."""
        poses = as_tensor(source_poses, "source_poses")
        if poses.dim() == 2:
            poses = poses.unsqueeze(0)
        check_shape(poses, "source_poses", (None, self.source_reference.shape[0], 3))
        check_finite(poses, "source_poses")
        return _frames(poses.double(), self.source_faces) @ self._src_frames_inv

    def _target_edges_t(self, vertices_w: np.ndarray) -> np.ndarray:
        """Transposed edge frames ``(3Ta, 3)`` of the active triangles of a welded target pose."""
        return edges_np(vertices_w, self._faces_act).reshape(-1, 3)

    def _source_frames(self, pose: np.ndarray) -> np.ndarray:
        return frames_np(pose, self._source_faces_np)

    def _source_edges(self, pose: np.ndarray) -> np.ndarray:
        return edges_np(pose, self._source_faces_np)

    def _source_gradients_np(self, pose: np.ndarray) -> np.ndarray:
        return self._source_frames(pose) @ self._src_frames_inv_np

    def _welded(self, vertices) -> np.ndarray:
        v = np.asarray(vertices, dtype=np.float64)
        out = np.zeros((self._nvw, 3))
        out[self._weld] = v  # welded copies coincide; any representative will do
        return out

    def _e3_source_triangles(self):
        """The source triangles whose gradients E3 needs, and the (pairs x those) averaging matrix."""
        if not hasattr(self, "_e3_sub"):
            p = self._pairs
            m = sp.csr_matrix((np.ones(len(p)), (p[:, 1], p[:, 0])),
                              shape=(self.target_faces.shape[0], self.source_faces.shape[0]))
            cnt = np.asarray(m.sum(axis=1)).ravel()
            avg = (self._e3_avg @ (sp.diags(1.0 / np.maximum(cnt, 1)) @ m)).tocsc()
            sub = np.unique(avg.nonzero()[1])
            self._e3_sub, self._e3_mix = sub, avg[:, sub].tocsr()
        return self._e3_sub, self._e3_mix

    def frame_inputs(self, gradients, previous=None, next=None, alpha: float = 1.0) -> tuple:
        """The stacked right-hand-side inputs of one frame and its total temporal weight.

        Args:
            gradients: ``(Ts, 3, 3)`` source gradients of this frame.
            previous: ``(Vt, 3)`` target pose of the previous frame (E5), or None.
            next: ``(Vt, 3)`` target pose of the next frame (E6), or None.
            alpha: E5's share ``w5 * alpha`` against E6's ``w6 * (1 - alpha)``.

        Returns:
            ``(inputs (3Ts + 3Ta + P + L, 3), temporal_weight)``: the source's and the temporal
            neighbours' transposed edge frames, E3 offsets and E4 Laplacian coordinates, the input
            of :meth:`system`'s ``rhs_op``.
        """
        g = gradients.double().numpy() if hasattr(gradients, "numpy") else np.asarray(gradients, dtype=np.float64)
        frames = g @ self._src_ref_frames_np  # V_f = S V_ref
        return self._inputs(frames.transpose(0, 2, 1), g, previous, next, alpha)

    def _inputs(self, src_edges: np.ndarray, gradients: Optional[np.ndarray], previous, next, alpha) -> tuple:
        """``src_edges``: the source pose's transposed frames ``(Ts, 3, 3)`` (rows e1, e2, e3)."""
        w = self.weights
        edges = src_edges.reshape(-1, 3)
        temporal = np.zeros((3 * self._na, 3))
        wt = 0.0
        for pose, weight in ((previous, w.w5 * alpha), (next, w.w6 * (1.0 - alpha))):
            if pose is not None and weight > 0:
                temporal += weight * self._target_edges_t(self._welded(pose))
                wt += weight
        delta = self._lap_delta
        if len(self._e3):
            sub, mix = self._e3_source_triangles()
            g_sub = gradients[sub] if gradients is not None else \
                src_edges[sub].transpose(0, 2, 1) @ self._src_frames_inv_np[sub]
            m = mix @ g_sub.reshape(-1, 9)  # (P, 9) mean source gradient at each pair's ends
            m[~self._e3_has] = np.eye(3).ravel()
            m = m.reshape(-1, 3, 3)
            off = np.einsum("pij,pj->pi", m, self._e3_ref_offset)
            if len(delta):
                # detail turns with the rotation part (polar decomposition) of the nearest pair's transform
                u, _, vt = np.linalg.svd(m)
                flip = np.linalg.det(u @ vt) < 0
                u[flip, :, -1] *= -1
                r = u @ vt
                has = self._lap_pair >= 0
                delta = delta.copy()
                delta[has] = np.einsum("pij,pj->pi", r[self._lap_pair[has]], delta[has])
        else:
            off = np.zeros((0, 3))
        return np.concatenate([edges, temporal, off, delta]), wt

    def solve_frame(self, source_pose=None, *, gradients=None, previous=None, next=None,
                    alpha: float = 1.0) -> torch.Tensor:
        """Transfer one source pose.

        Args:
            source_pose: ``(Vs, 3)`` source vertices of this frame (or give ``gradients``).
            gradients: ``(Ts, 3, 3)`` precomputed source gradients (from :meth:`source_gradients`).
            previous: ``(Vt, 3)`` the target's previous frame, for E5 (None: no E5 this frame).
            next: ``(Vt, 3)`` the target's next frame, for E6 (None: no E6).
            alpha: temporal distance ratio between the neighbouring keyframes (thesis eq. 3.10); 1
                uses E5 alone.

        Returns:
            ``(Vt, 3)`` float64 target vertices.
        """
        src_edges = None
        if gradients is None:
            if source_pose is None:
                raise InputError("solve_frame: expected source_pose or gradients, got neither")
            pose = as_tensor(source_pose, "source_pose")
            check_shape(pose, "source_pose", (self.source_reference.shape[0], 3))
            check_finite(pose, "source_pose")
            src_edges = self._source_edges(pose.double().numpy())
            displacement = pose.double() - self.source_reference
        else:
            gradients = as_tensor(gradients, "gradients")
            check_shape(gradients, "gradients", (self.source_faces.shape[0], 3, 3))
            displacement = None
        if not 0.0 <= float(alpha) <= 1.0:
            raise InputError(f"alpha: expected a value in [0, 1], got {alpha}")
        vt = self.target_reference.shape[0]
        for name, pose in (("previous", previous), ("next", next)):
            if pose is not None:
                check_shape(as_tensor(pose, name), name, (vt, 3))
        prev_np = None if previous is None else as_tensor(previous, "previous").double().numpy()
        next_np = None if next is None else as_tensor(next, "next").double().numpy()
        if src_edges is not None:
            inputs, wt = self._inputs(src_edges, None, prev_np, next_np, alpha)
        else:
            inputs, wt = self.frame_inputs(gradients, prev_np, next_np, alpha)
        w = self.weights
        temporal = [(prev_np, w.w5 * alpha), (next_np, w.w6 * (1.0 - alpha))]
        return torch.from_numpy(self._solve(inputs, wt, displacement, temporal))

    def _centroids(self, y_welded: np.ndarray) -> np.ndarray:
        return np.stack([np.bincount(self._group, y_welded[:, c], self._ngroups) for c in range(3)], 1) / \
            np.bincount(self._group, minlength=self._ngroups)[:, None]

    def _solve(self, inputs: np.ndarray, wt: float, displacement: Optional[torch.Tensor],
               temporal: Sequence = ()) -> np.ndarray:
        s = self._solver(wt)
        rhs = s.rhs_op @ inputs + s.rhs_const
        yk = s.factor.solve(rhs)
        y = np.empty((self._nvw, 3))
        y[self._pin] = self._y_pin
        keep_v = self._keep[:self._nvw]
        y[keep_v] = yk[:int(keep_v.sum())]
        # translation: each group's centroid follows its source points (see the module doc)
        if displacement is not None:
            disp = (self._follow @ displacement.numpy()) @ self._sim.T  # (groups + 1, 3)
            target_centroid = self._group_ref_centroid + disp[self._group_of_follow]
        else:
            target_centroid = self._group_ref_centroid
        # the temporal terms smooth translation like they smooth gradients: E1 against E5/E6 weights
        total = self.weights.w1
        target_centroid = self.weights.w1 * target_centroid
        for pose, weight in temporal:
            if pose is not None and weight > 0:
                target_centroid = target_centroid + weight * self._centroids(self._welded(pose))
                total += weight
        target_centroid = target_centroid / total
        y += (target_centroid - self._centroids(y))[self._group]
        return y[self._weld]

    def transfer(self, source_poses, initial=None, progress: bool = False, two_sided: bool = True,
                 dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """Transfer a clip, each frame pulled towards its neighbours (E5).

        Args:
            source_poses: ``(F, Vs, 3)`` source vertices.
            initial: ``(Vt, 3)`` target pose that frame 0 follows through E5 (the thesis's first-frame
                keyframe); None solves frame 0 without E5.
            progress: show a progress bar.
            two_sided: E5 both ways: a forward pass (each frame pulled towards the previous one, as
                in the thesis) and a backward pass (towards the next one), averaged. One pass alone
                lags (or leads) its source by about a frame; the average of the two is a zero-phase
                smoothing, so the smoothed clip stays in time with the unsmoothed one. False: the
                forward pass alone. Without E5 (``w5 = 0``) both give the same frames.
            dtype: of the result (the solves run in float64); :func:`deformation_transfer` passes the
                input's.

        Returns:
            ``(F, Vt, 3)`` target poses of ``dtype``.
        """
        poses = as_tensor(source_poses, "source_poses")
        check_shape(poses, "source_poses", ("F", self.source_reference.shape[0], 3))
        check_finite(poses, "source_poses")
        if poses.shape[0] == 0:
            raise InputError("source_poses: expected at least one frame, got 0")
        poses = poses.double()
        poses_np = poses.numpy()
        prev = None if initial is None else as_tensor(initial, "initial").double().numpy()
        if prev is not None:
            check_shape(torch.from_numpy(prev), "initial", (self.target_reference.shape[0], 3))
        n = poses.shape[0]
        out = np.empty((n, self.target_reference.shape[0], 3))
        backward = two_sided and self.weights.w5 > 0 and n > 1
        edges = [None] * n
        for f in tqdm(range(n), desc="deformation transfer", disable=not progress, leave=False):
            edges[f] = self._source_edges(poses_np[f])
            inputs, wt = self._inputs(edges[f], None, prev, None, 1.0)
            out[f] = self._solve(inputs, wt, poses[f] - self.source_reference, [(prev, self.weights.w5)])
            prev = out[f]
        if backward:
            # the same recursion in reverse time: the last frame starts alone, as frame 0 does without
            # `initial`; each earlier frame is pulled towards its successor's backward result
            nxt, back = None, np.empty_like(out)
            first = None if initial is None else as_tensor(initial, "initial").double().numpy()
            for f in range(n - 1, -1, -1):
                if f == 0 and first is not None:
                    nxt = first  # the given first frame is a keyframe: frame 0 follows it both ways
                inputs, wt = self._inputs(edges[f], None, nxt, None, 1.0)
                back[f] = self._solve(inputs, wt, poses[f] - self.source_reference, [(nxt, self.weights.w5)])
                nxt = back[f]
            out = 0.5 * (out + back)
        return torch.from_numpy(out).to(dtype)


def deformation_transfer(source_reference, source_poses, source_faces, target_reference, target_faces,
                         markers=None, *, w1: float = 1.0, w2: float = 1.0, w3: float = 2.0, w4: float = 1.0,
                         w5: Optional[float] = None, sequence: bool = False,
                         correspondence: Optional[Correspondence] = None, initial=None, two_sided: bool = True,
                         progress: bool = False, **options) -> torch.Tensor:
    """Transfer a source animation onto a target mesh (thesis eq. 3.3; Sumner and Popovic 2004).

    Args:
        source_reference: ``(Vs, 3)`` source rest pose, file units, right-handed, y up.
        source_poses: ``(F, Vs, 3)`` source animation (same vertex order as the reference).
        source_faces: ``(Ts, 3)`` int64.
        target_reference: ``(Vt, 3)`` target rest pose. target_faces: ``(Tt, 3)`` int64.
        markers: ``(M, 2)`` (source vertex, target vertex) pairs, or a marker file; needed unless
            ``correspondence`` is given.
        w1, w2, w3, w4, w5: weights of E1 (correspondence), E2 (orphans), E3 (between components),
            E4 (Laplacian detail) and E5 (temporal); the thesis's defaults. ``w5=None``:
            :func:`temporal_weight` (1 for an animation, 0 for a pose set).
        sequence: the poses are frames of one animation (temporal coherence makes sense); False
            (default): a set of separate poses, each transferred on its own.
        two_sided: E5 towards both neighbours (see :meth:`DeformationTransfer.transfer`).
        correspondence: a precomputed :class:`Correspondence` (skips :func:`correspond`).
        initial: ``(Vt, 3)`` pose frame 0 is pulled towards by E5 (None: frame 0 without E5).
        progress: show progress bars.
        **options: passed to :class:`DeformationTransfer` (``weld_tolerance``, ``proximity``, ``warn``)
            and to :func:`correspond` (``weld_tolerance``, ``smoothness_weight``, ``identity_weight``,
            ``closest_weights``, ``max_distance``, ``centroid_threshold``, ``marker_source``).

    Returns:
        ``(F, Vt, 3)`` target poses, of ``source_poses``'s floating dtype (float32 for other input).
    """
    dt_keys = {"weld_tolerance", "proximity", "warn"}
    corr_keys = {"smoothness_weight", "identity_weight", "closest_weights", "max_distance", "centroid_threshold",
                 "marker_source", "weld_tolerance"}  # weld_tolerance: both steps weld alike
    unknown = set(options) - dt_keys - corr_keys
    if unknown:
        raise InputError(f"deformation_transfer: unknown options {sorted(unknown)}; expected some of "
                         f"{sorted(dt_keys | corr_keys)}")
    if correspondence is None:
        if markers is None:
            raise InputError("markers: required when no correspondence is given (pairs of source vertex, "
                             "target vertex)")
        from .markers import load_markers
        if isinstance(markers, (str, bytes)) or hasattr(markers, "__fspath__"):
            options.setdefault("marker_source", str(markers))
            markers = load_markers(markers)
        correspondence = correspond(source_reference, source_faces, target_reference, target_faces, markers,
                                    progress=progress, **{k: v for k, v in options.items() if k in corr_keys})
    dt = DeformationTransfer(source_reference, source_faces, target_reference, target_faces, correspondence,
                             TransferWeights(w1, w2, w3, w4, temporal_weight(w5, sequence)),
                             **{k: v for k, v in options.items() if k in dt_keys})
    poses = as_tensor(source_poses, "source_poses")
    dtype = poses.dtype if poses.is_floating_point() else torch.float32
    return dt.transfer(poses, initial=initial, progress=progress, two_sided=two_sided, dtype=dtype)


def temporal_weight(w5: Optional[float], sequence: bool) -> float:
    """E5's weight: ``w5`` when given, else 1 (the thesis's ``w5 = w1``) for an animation and 0 for a
    pose set. Separate poses (Sumner's horse, cat) are not a clip: pulling each towards the previous
    one blends them (the horse onto itself lands 17 % of the diagonal off its poses with ``w5 = 1``)."""
    if w5 is None:
        return 1.0 if sequence else 0.0
    return float(w5)


def edge_length_distortion(reference, poses, faces, *, per_component: bool = True) -> dict:
    """How much the poses stretch the reference's edges, per connected component or over the mesh.

    Args:
        reference: ``(V, 3)``. poses: ``(F, V, 3)``. faces: ``(T, 3)`` int64.
        per_component: one entry per connected component (False: one over the whole mesh).

    Returns:
        ``{component: {"median": m, "p95": p, "max": x}}`` of ``|len_pose / len_ref - 1|`` over all
        edges of the component (zero-length reference edges skipped) and all frames; with
        ``per_component=False``, the ``{"median", "p95", "max"}`` over every edge and frame.
    """
    reference, faces = _check_mesh(reference, faces, "reference")
    poses = as_tensor(poses, "poses")
    check_shape(poses, "poses", (None, reference.shape[0], 3))
    f = faces.numpy()
    edges = unique_pairs(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), reference.shape[0])
    _, comp = vertex_components(reference.shape[0], faces)
    ecomp = comp.numpy()[edges[:, 0]]
    ref = reference.double().numpy()
    p = poses.double().numpy()
    l0 = np.linalg.norm(ref[edges[:, 0]] - ref[edges[:, 1]], axis=1)
    keep = l0 > 0  # edges of degenerate triangles have no length to keep
    edges, ecomp, l0 = edges[keep], ecomp[keep], l0[keep]
    lf = np.linalg.norm(p[:, edges[:, 0]] - p[:, edges[:, 1]], axis=2)
    dev = np.abs(lf / np.maximum(l0, 1e-300) - 1.0)

    def stats(d):
        return {"median": float(np.median(d)), "p95": float(np.percentile(d, 95)), "max": float(d.max())}

    if not per_component:
        return stats(dev.ravel())
    return {int(c): stats(dev[:, ecomp == c].ravel()) for c in np.unique(ecomp)}


def jitter(poses) -> float:
    """Mean norm of the vertices' second difference over time, ``|x[f+1] - 2 x[f] + x[f-1]|``.

    Args:
        poses: ``(F, V, 3)``, F >= 3 (fewer frames give 0).

    Returns:
        The mean, in the poses' units.
    """
    p = as_tensor(poses, "poses").double()
    check_shape(p, "poses", ("F", "V", 3))
    if p.shape[0] < 3:
        return 0.0
    return float(torch.linalg.norm(p[2:] - 2 * p[1:-1] + p[:-2], dim=-1).mean())
