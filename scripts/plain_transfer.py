"""A plain scipy implementation of Sumner and Popovic's deformation transfer (SIGGRAPH 2004).

Written from the paper, independently of ``torchretarget.transfer``: it is the speed reference of
``scripts/bench_transfer.py`` and an independent check of our transfer. Only numpy and scipy.

* Deformation gradients (paper section 3): each triangle gets a fourth vertex
  ``v4 = v1 + (v2 - v1) x (v3 - v1) / sqrt(|(v2 - v1) x (v3 - v1)|)``; with ``V = [v2 - v1, v3 - v1, v4 - v1]``
  the gradient from the reference to a pose is ``Q = V_pose V_ref^-1``, linear in the vertices.
* Correspondence (section 5): the source reference, aligned to the target by the similarity that
  best maps its markers onto the target's, is deformed onto the target by minimising
  ``ws E_S + wi E_I + wc E_C`` over its vertices and fourth vertices, markers held on their targets:
  ``E_S`` the difference of adjacent triangles' gradients, ``E_I`` each gradient's difference from
  the identity, ``E_C`` each vertex's distance to its closest valid target point (normals less than
  90 degrees apart), ``wc`` raised over the rounds (``ws = 1``, ``wi = 0.001``, ``wc = 1 .. 5000``, as
  in the paper). Triangles are then paired when their centroids are close and their normals agree,
  from each side.
* Transfer (section 4): the target's vertices minimise ``sum ||S_s - T_t||_F^2`` over the pairs, one
  vertex held (translation is free); the normal equations are factored once (``splu``) and every
  pose is a back-substitution.

    python scripts/plain_transfer.py SOURCE_REF.obj TARGET_REF.obj MARKERS.cons POSE.obj [POSE.obj ...]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.spatial import cKDTree


def read_obj(path):
    """``(V, 3)`` vertices and ``(T, 3)`` 0-based triangles (polygons fanned) of an OBJ file."""
    verts, faces = [], []
    with open(path) as fh:
        for line in fh:
            parts = line.split()
            if not parts:
                continue
            if parts[0] == "v":
                verts.append([float(x) for x in parts[1:4]])
            elif parts[0] == "f":
                idx = [int(p.split("/")[0]) for p in parts[1:]]
                idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
                faces.extend([idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1))
    return np.asarray(verts, dtype=np.float64), np.asarray(faces, dtype=np.int64)


def read_cons(path):
    """Sumner's ``.cons`` marker file: the count, then ``source target`` per line (0-based)."""
    rows = [line.replace(",", " ").split() for line in open(path) if line.strip()]
    return np.asarray([[int(a), int(b)] for a, b, *_ in rows[1:]], dtype=np.int64)


def gradient_matrix(vertices, faces):
    """Sparse ``(9T, V + T)`` map from (vertices, fourth vertices) to the stacked gradients ``Q`` (row-major).

    ``Q = V W`` with ``W = V_ref^-1``: entry ``Q[r, c] = sum_k V[r, k] W[k, c]``, and the columns of ``V``
    are ``x_{k+1} - x_0`` (``x_3`` the fourth vertex) for each coordinate ``r`` alike, so one matrix
    serves the three coordinates: ``Q[:, c] = sum_k W[k, c] (x_{k+1} - x_0)``.
    Returns ``(D (3T, V + T), W)`` with ``D`` acting on one coordinate and giving, per triangle, the
    three entries ``c = 0, 1, 2`` of that coordinate's row of ``Q``.
    """
    nv, nt = len(vertices), len(faces)
    v1, v2, v3 = (vertices[faces[:, k]] for k in range(3))
    n = np.cross(v2 - v1, v3 - v1)
    v4 = v1 + n / np.sqrt(np.linalg.norm(n, axis=1))[:, None]
    ref = np.stack([v2 - v1, v3 - v1, v4 - v1], axis=2)  # columns
    w = np.linalg.inv(ref)
    cols = np.stack([faces[:, 1], faces[:, 2], nv + np.arange(nt)], 1)
    rows, cc, vals = [], [], []
    for c in range(3):
        r = 3 * np.arange(nt) + c
        for k in range(3):
            rows += [r, r]
            cc += [cols[:, k], faces[:, 0]]
            vals += [w[:, k, c], -w[:, k, c]]
    D = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cc))), shape=(3 * nt, nv + nt))
    return D, v4


def gradients(vertices, faces, ref_inv):
    """``(T, 3, 3)`` gradients ``V_pose V_ref^-1`` of a pose."""
    v1, v2, v3 = (vertices[faces[:, k]] for k in range(3))
    n = np.cross(v2 - v1, v3 - v1)
    v4 = v1 + n / np.sqrt(np.linalg.norm(n, axis=1))[:, None]
    return np.stack([v2 - v1, v3 - v1, v4 - v1], axis=2) @ ref_inv


def face_normals(vertices, faces):
    n = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def vertex_normals(vertices, faces):
    fn = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
    vn = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(vn, faces[:, k], fn)
    return vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)


def adjacent_triangles(faces):
    """``(A, 2)`` pairs of triangles sharing an edge."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    tri = np.tile(np.arange(len(faces)), 3)
    key = e[:, 0] * (faces.max() + 1) + e[:, 1]
    order = np.argsort(key, kind="stable")
    key, tri = key[order], tri[order]
    same = key[1:] == key[:-1]
    return np.stack([tri[:-1][same], tri[1:][same]], 1)


def similarity(src, dst):
    """Least-squares ``dst ~ s R src + t`` (Umeyama)."""
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    u, sig, vt = np.linalg.svd(b.T @ a / len(src))
    d = np.array([1.0, 1.0, np.sign(np.linalg.det(u) * np.linalg.det(vt))])
    r = u @ np.diag(d) @ vt
    s = (sig * d).sum() / ((a ** 2).sum() / len(src))
    return s, r, md - s * r @ ms


def correspondence(sv, sf, tv, tf, markers, ws=1.0, wi=0.001, wcs=(1.0, 10.0, 100.0, 1000.0, 5000.0),
                   max_distance=0.1, centroid_threshold=0.05):
    """Triangle pairs ``(C, 2)`` (source, target) and the deformed source (target units)."""
    s, r, t = similarity(sv[markers[:, 0]], tv[markers[:, 1]])
    centre, diag = tv.mean(0), np.linalg.norm(tv.max(0) - tv.min(0))
    src = ((s * sv @ r.T + t) - centre) / diag
    tgt = (tv - centre) / diag
    nv, nt = len(src), len(sf)
    D, v4 = gradient_matrix(src, sf)
    adj = adjacent_triangles(sf)
    # E_S: rows of triangle i minus rows of triangle j; E_I: rows minus the identity's
    pick = lambda tris: sp.csr_matrix((np.ones(3 * len(tris)), (np.arange(3 * len(tris)),
                                                                (3 * tris[:, None] + np.arange(3)).ravel())),
                                      shape=(3 * len(tris), 3 * nt))
    DS = (pick(adj[:, 0]) - pick(adj[:, 1])) @ D
    AS, AI = (DS.T @ DS).tocsr(), (D.T @ D).tocsr()
    x = np.concatenate([src, v4])
    fixed = np.zeros(nv + nt, dtype=bool)
    fixed[markers[:, 0]] = True
    x[markers[:, 0]] = (tv[markers[:, 1]] - centre) / diag
    free = ~fixed
    tree = cKDTree(tgt)
    tn = vertex_normals(tgt, tf)
    for wc in (0.0, *wcs):
        M = (ws * AS + wi * AI).tolil()
        b = np.zeros((nv + nt, 3))
        for c in range(3):  # E_I's right-hand side: D^T (rows of the identity)
            b[:, c] = wi * (D.T @ np.tile(np.eye(3)[c], nt))
        if wc > 0:
            n = vertex_normals(x[:nv], sf)
            dist, idx = tree.query(x[:nv], k=8, distance_upper_bound=max_distance)
            valid = idx < len(tgt)
            dots = np.einsum("nkc,nc->nk", tn[np.where(valid, idx, 0)], n)
            ok = valid & (dots > 0)
            has = ok.any(1)
            best = idx[np.arange(nv), ok.argmax(1)]
            wv = np.zeros(nv + nt)
            wv[:nv][has] = wc
            M = M + sp.diags(wv)
            b[:nv][has] += wc * tgt[best[has]]
        M = sp.csr_matrix(M)
        Mff = M[free][:, free].tocsc()
        rhs = b[free] - M[free][:, fixed] @ x[fixed]
        x[free] = spla.spsolve(Mff, rhs)
    deformed = x[:nv]
    sc, tc = deformed[sf].mean(1), tgt[tf].mean(1)
    sn, tnf = face_normals(deformed, sf), face_normals(tgt, tf)
    pairs = set()
    for a_c, a_n, b_c, b_n, flip in ((tc, tnf, sc, sn, True), (sc, sn, tc, tnf, False)):
        dist, idx = cKDTree(b_c).query(a_c, k=16, distance_upper_bound=centroid_threshold)
        valid = idx < len(b_c)
        dots = np.einsum("nkc,nc->nk", b_n[np.where(valid, idx, 0)], a_n)
        ok = valid & (dots > 0)
        for i in np.nonzero(ok.any(1))[0]:
            j = int(idx[i, ok[i].argmax()])
            pairs.add((j, int(i)) if flip else (int(i), j))
    return np.asarray(sorted(pairs), dtype=np.int64), deformed * diag + centre


class Transfer:
    """Factored once for a target and its pairs; :meth:`__call__` transfers one source pose."""

    def __init__(self, sv, sf, tv, tf, pairs):
        self.sf, self.pairs = sf, pairs
        v1, v2, v3 = (sv[sf[:, k]] for k in range(3))
        n = np.cross(v2 - v1, v3 - v1)
        v4 = v1 + n / np.sqrt(np.linalg.norm(n, axis=1))[:, None]
        self.src_inv = np.linalg.inv(np.stack([v2 - v1, v3 - v1, v4 - v1], axis=2))
        D, _ = gradient_matrix(tv, tf)
        nt = len(tf)
        rows = (3 * pairs[:, 1][:, None] + np.arange(3)).ravel()
        self.E = sp.csr_matrix(D[rows])  # (3C, V + T): one block per pair
        # unknowns: what the pairs touch, less one held vertex (translation); the rest keeps its place
        self.free = np.asarray(abs(self.E).sum(axis=0)).ravel() > 0
        self.held = int(np.argmax(self.free[:len(tv)]))
        self.free[self.held] = False
        self.rest = np.concatenate([tv, np.zeros((nt, 3))])
        Ef = self.E[:, self.free]
        self.Et = Ef.T.tocsr()
        self.lu = spla.splu((self.Et @ Ef).tocsc())
        self.e0 = self.E[:, self.held].toarray().ravel()
        self.nv = len(tv)

    def __call__(self, pose):
        S = gradients(pose, self.sf, self.src_inv)[self.pairs[:, 0]]  # (C, 3, 3), rows r: coordinate r
        x = self.rest.copy()
        for r in range(3):
            c = S[:, r, :].ravel() - self.e0 * x[self.held, r]
            x[self.free, r] = self.lu.solve(self.Et @ c)
        return x[:self.nv]


def transfer_poses(sv, sf, tv, tf, markers, poses):
    """Correspondence, then every pose: ``(F, Vt, 3)``."""
    pairs, _ = correspondence(sv, sf, tv, tf, markers)
    tr = Transfer(sv, sf, tv, tf, pairs)
    return np.stack([tr(p) for p in poses]), pairs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("source_reference")
    ap.add_argument("target_reference")
    ap.add_argument("markers")
    ap.add_argument("poses", nargs="+")
    args = ap.parse_args()
    sv, sf = read_obj(args.source_reference)
    tv, tf = read_obj(args.target_reference)
    poses = [read_obj(p)[0] for p in args.poses]
    t0 = time.perf_counter()
    out, pairs = transfer_poses(sv, sf, tv, tf, read_cons(args.markers), poses)
    print(f"{len(pairs)} pairs, {len(poses)} poses in {time.perf_counter() - t0:.2f} s; output {out.shape}")


if __name__ == "__main__":
    main()
