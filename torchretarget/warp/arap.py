"""As-rigid-as-possible shape manipulation (Igarashi, Moscovich and Hughes 2005), two-step closed form.

Step one (scale-free construction, equations (2)-(3) of the cartoon paper): each corner ``v_k`` of
a rest triangle is written in the frame of the opposite edge ``(v_i, v_j)``,
``v_k = v_i + x (v_j - v_i) + y R90 (v_j - v_i)``; the energy
``E1 = sum_t w_t sum_{3 corners} |v_k' - v_i' - x (v_j' - v_i') - y R90 (v_j' - v_i')|^2`` only allows
rotations and uniform scales per triangle. Step two (scale adjustment): every intermediate triangle
is fitted by a similarity of its rest triangle (least squares over its three corners), rescaled
to the rest size (a rotated copy), and ``E2 = sum_t w_t sum_edges |(v_j'' - v_i'') - f_ij|^2``
(equation (4)) is minimised for the fitted edges ``f``.

Both energies are quadratic; the handles are hard linear constraints ``C v = q``. Everything that
does not depend on the frame is precomputed once: with ``Gr = G + C^T C`` (same constrained minimiser,
but positive definite), the step-one solution is ``v' = Q1 q`` (``Q1`` is ``2V x 2K``), and the step-two
solution is ``v'' = P b + Q2 q`` with ``b = D^T W f`` (``P`` dense ``V x V``, ``Q2`` ``V x K``). A frame then
costs two matrix products, and a clip of F frames is solved at once as ``(V, V) @ (V, 2F)``.
"""
from __future__ import annotations


import numpy as np
import torch

from ..core.checks import as_tensor, batchify, check_finite, check_shape
from ..core.errors import ConvergenceError, InputError
from ..mesh2d.handles import Handles, as_barycentric, constraint_matrix

_SPARSE_COLUMNS = 32  # up to this many right-hand sides (2 per frame), step two uses the sparse LU factor
_EDGES = ((0, 1, 2), (1, 2, 0), (2, 0, 1))  # (i, j, k): corner k expressed in the frame of edge i -> j


def _r90(e: torch.Tensor) -> torch.Tensor:
    """The 90-degree rotation used by the local frames: ``(a, b) -> (b, -a)``."""
    return torch.stack([e[..., 1], -e[..., 0]], -1)


def local_coordinates(rest_vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """``(T, 3, 2)`` coordinates ``(x, y)`` of corner k in the frame of edge (i, j), for the three (i, j, k).

    Args:
        rest_vertices: ``(V, 2)``.
        faces: ``(T, 3)`` int64.
    """
    out = []
    for i, j, k in _EDGES:
        vi, vj, vk = (rest_vertices[faces[:, n]] for n in (i, j, k))
        e, d = vj - vi, vk - vi
        n2 = (e * e).sum(-1)
        out.append(torch.stack([(d * e).sum(-1) / n2, (d * _r90(e)).sum(-1) / n2], -1))
    return torch.stack(out, 1)


def step_one_operator(rest_vertices: torch.Tensor, faces: torch.Tensor, weights=None):
    """Sparse ``R1 (6T, 2V)``: the step-one residuals (equation (2)) over ``z = [x (V); y (V)]``.

    ``E1 = |R1 z|^2``; rows are scaled by the square roots of the per-triangle ``weights``.
    """
    import scipy.sparse as sp
    V, T = rest_vertices.shape[0], faces.shape[0]
    fn = faces.numpy()
    sw = np.ones(T) if weights is None else np.sqrt(np.asarray(weights, dtype=np.float64))
    xy = local_coordinates(rest_vertices, faces).numpy()  # (T, 3, 2)
    rows, cols, vals = [], [], []
    for n, (i, j, k) in enumerate(_EDGES):
        vi, vj, vk = fn[:, i], fn[:, j], fn[:, k]
        x, y = xy[:, n, 0], xy[:, n, 1]
        rx = (np.arange(T) * 3 + n) * 2
        ry = rx + 1
        # r_x = vk_x - (1-x) vi_x - x vj_x - y vj_y + y vi_y
        for r_, c_, v_ in ((rx, vk, 1.0 + 0 * x), (rx, vi, -(1 - x)), (rx, vj, -x), (rx, V + vj, -y),
                           (rx, V + vi, y),
                           # r_y = vk_y - (1-x) vi_y - x vj_y + y vj_x - y vi_x
                           (ry, V + vk, 1.0 + 0 * x), (ry, V + vi, -(1 - x)), (ry, V + vj, -x), (ry, vj, y),
                           (ry, vi, -y)):
            rows.append(r_)
            cols.append(c_)
            vals.append(v_ * sw)
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(6 * T, 2 * V))


def edge_operator(faces: torch.Tensor, weights=None, n_vertices: int = None):
    """Sparse ``D (3T, V)``: the edges ``v_j - v_i`` of every triangle (equation (4)), rows scaled by
    the square roots of the per-triangle ``weights``."""
    import scipy.sparse as sp
    fn = faces.numpy()
    T = fn.shape[0]
    V = int(fn.max()) + 1 if n_vertices is None else n_vertices
    sw = np.ones(T) if weights is None else np.sqrt(np.asarray(weights, dtype=np.float64))
    er = np.arange(3 * T)
    ei, ej = fn[:, [0, 1, 2]].ravel(), fn[:, [1, 2, 0]].ravel()
    swe = np.repeat(sw, 3)
    return sp.csr_matrix((np.concatenate([swe, -swe]), (np.concatenate([er, er]), np.concatenate([ej, ei]))),
                         shape=(3 * T, V))


def scale_free_energy(vertices, rest_vertices, faces, weights=None) -> torch.Tensor:
    """Step-one energy ``E1`` (equation (3)) of deformed vertices.

    Args:
        vertices: ``(B, V, 2)`` or ``(V, 2)`` deformed positions.
        rest_vertices: ``(V, 2)``.
        faces: ``(T, 3)`` int64.
        weights: optional ``(T,)`` per-triangle rigidity.

    Returns:
        ``(B,)`` (or a scalar for unbatched input); zero for any similarity of the rest mesh.

    Convention: pixel coordinates, x right, y down.
    """
    v = torch.as_tensor(vertices)
    v, unbatched = batchify(v, 2)
    rest = torch.as_tensor(rest_vertices, dtype=v.dtype)
    xy = local_coordinates(rest, faces).to(v.dtype)
    total = 0.0
    for n, (i, j, k) in enumerate(_EDGES):
        vi, vj, vk = v[:, faces[:, i]], v[:, faces[:, j]], v[:, faces[:, k]]
        e = vj - vi
        desired = vi + xy[:, n, 0:1] * e + xy[:, n, 1:2] * _r90(e)
        r = ((vk - desired) ** 2).sum(-1)  # (B, T)
        total = total + (r if weights is None else r * torch.as_tensor(weights, dtype=v.dtype))
    out = total.sum(-1)
    return out[0] if unbatched else out


def fitted_edges(intermediate, rest_vertices, faces) -> torch.Tensor:
    """Step two's triangle fitting: the rest triangle rotated onto each intermediate triangle.

    Igarashi et al. fit each intermediate triangle, in the least-squares sense over its corners, by a
    similarity of its rest triangle, then scale it back to the rest size about its centroid. The
    similarity fit has the closed form ``a + i b = sum_i conj(p_i) v_i / sum_i |p_i|^2`` (corners
    centred, as complex numbers), so the fitted triangle is the rest triangle rotated by
    ``arg(a + i b)``; only its edges enter equation (4).

    Args:
        intermediate: ``(B, V, 2)`` step-one result.
        rest_vertices: ``(V, 2)``.
        faces: ``(T, 3)``.

    Returns:
        ``(B, T, 3, 2)`` fitted edge vectors ``v1 - v0, v2 - v1, v0 - v2``.
    """
    inter, unbatched = batchify(torch.as_tensor(intermediate), 2)
    rest = torch.as_tensor(rest_vertices, dtype=inter.dtype)
    B, V = inter.shape[:2]
    X, Y = inter[..., 0].T, inter[..., 1].T  # (V, B)
    fx, fy = _fitted_edges_vb(X, Y, *_rest_frames(rest, faces), faces)  # (3T, B) each
    T = faces.shape[0]
    out = torch.stack([fx.T.reshape(B, T, 3), fy.T.reshape(B, T, 3)], -1)
    return out[0] if unbatched else out


def _rest_frames(rest: torch.Tensor, faces: torch.Tensor) -> tuple:
    """Centred rest corners ``(T, 3)`` x and y, and rest edges ``(T, 3)`` x and y (v1-v0, v2-v1, v0-v2)."""
    tri = rest[faces]  # (T, 3, 2)
    pc = tri - tri.mean(1, keepdim=True)
    edges = tri[:, [1, 2, 0]] - tri
    return pc[..., 0], pc[..., 1], edges[..., 0], edges[..., 1]


def _fitted_edges_vb(X, Y, pcx, pcy, ex, ey, faces):
    """Fitted edges in vertex-major layout: ``X, Y (V, B)`` -> ``fx, fy (3T, B)`` (row ``3 t + edge``)."""
    Xt, Yt = X[faces], Y[faces]  # (T, 3, B)
    c = (pcx[..., None] * Xt + pcy[..., None] * Yt).sum(1)  # (T, B)
    s = (pcx[..., None] * Yt - pcy[..., None] * Xt).sum(1)
    n = torch.sqrt(c * c + s * s)
    ok = n > 0
    cos = torch.where(ok, c / n.clamp_min(1e-300), torch.ones_like(c))  # a collapsed triangle keeps its rest angle
    sin = torch.where(ok, s / n.clamp_min(1e-300), torch.zeros_like(s))
    cos, sin = cos[:, None], sin[:, None]  # (T, 1, B)
    fx = cos * ex[..., None] - sin * ey[..., None]
    fy = sin * ex[..., None] + cos * ey[..., None]
    return fx.reshape(-1, X.shape[1]), fy.reshape(-1, X.shape[1])


def scale_adjust_energy(vertices, fitted, faces, weights=None) -> torch.Tensor:
    """Step-two energy ``E2`` (equation (4)) of vertices against fitted edges.

    Args:
        vertices: ``(B, V, 2)`` or ``(V, 2)``.
        fitted: ``(B, T, 3, 2)`` or ``(T, 3, 2)`` fitted edge vectors (from :func:`fitted_edges`).
        faces: ``(T, 3)``.
        weights: optional ``(T,)``.

    Returns:
        ``(B,)`` or a scalar.
    """
    v = torch.as_tensor(vertices)
    v, unbatched = batchify(v, 2)
    f, _ = batchify(torch.as_tensor(fitted, dtype=v.dtype), 3)
    tri = v[:, faces]
    edges = torch.stack([tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 1], tri[:, :, 0] - tri[:, :, 2]], 2)
    r = ((edges - f) ** 2).sum((-1, -2))  # (B, T)
    if weights is not None:
        r = r * torch.as_tensor(weights, dtype=v.dtype)
    out = r.sum(-1)
    return out[0] if unbatched else out


def _check_components(faces: np.ndarray, V: int, hidx: np.ndarray, hw: np.ndarray, hpos: np.ndarray,
                      eps: float) -> None:
    """Every connected part of the mesh needs two distinct handle points, else the system is singular."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components
    rows = np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2]])
    cols = np.concatenate([faces[:, 1], faces[:, 2], faces[:, 0]])
    n, label = connected_components(sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(V, V)),
                                    directed=False)
    used = np.zeros(V, dtype=bool)
    used[faces.ravel()] = True
    if not used.all():
        raise InputError(f"faces: vertices {np.nonzero(~used)[0][:5].tolist()}... belong to no triangle; remove "
                         "unused vertices")
    for part in range(n):
        on = (hw > 0) & (label[hidx] == part)  # handle corners lying on this part
        ks = np.nonzero(on.any(1))[0]
        pts = hpos[ks]
        if len(ks) == 0 or float(np.abs(pts - pts[0]).max()) <= eps:
            size = int((label == part).sum())
            raise InputError(f"handles: the mesh part of {size} vertices around vertex "
                             f"{int(np.nonzero(label == part)[0][0])} has {len(ks)} distinct handle(s); every "
                             "connected part needs at least two, or its position is undetermined")


class ARAPDeformer:
    """Igarashi et al.'s two-step as-rigid-as-possible deformer, factored once, solved per frame.

    Args:
        rest_vertices: ``(V, 2)`` rest mesh.
        faces: ``(T, 3)`` int64 triangles (either orientation).
        handles: ``(K,)`` int64 vertex indices or :class:`~torchretarget.mesh2d.handles.BarycentricHandles`.
        weights: optional ``(T,)`` positive per-triangle rigidity (larger = stiffer), default 1.
        dtype: precision of the precomputed operators and of the solves (float64 by default).

    Convention: pixel coordinates, x right, y down.

    Example:
        >>> arap = ARAPDeformer(mesh.vertices, mesh.faces, handles)  # doctest: +SKIP
        >>> verts = arap.solve(handle_paths)  # (F, K, 2) -> (F, V, 2)  # doctest: +SKIP
    """

    def __init__(self, rest_vertices, faces, handles: Handles, weights=None, dtype: torch.dtype = torch.float64):
        import scipy.sparse as sp
        import scipy.sparse.linalg as spla

        rest = as_tensor(rest_vertices, "rest_vertices", dtype=torch.float64)
        V = check_shape(rest, "rest_vertices", ("V", 2))["V"]
        check_finite(rest, "rest_vertices")
        f = as_tensor(faces, "faces")
        if f.is_floating_point():
            raise InputError(f"faces: expected integer vertex indices, got {f.dtype}")
        f = f.to(torch.int64)
        T = check_shape(f, "faces", ("T", 3))["T"]
        if T == 0:
            raise InputError("faces: expected at least one triangle, got none")
        if int(f.min()) < 0 or int(f.max()) >= V:
            raise InputError(f"faces: expected indices in [0, {V}), got range [{int(f.min())}, {int(f.max())}]")
        a, b, c = rest[f[:, 0]], rest[f[:, 1]], rest[f[:, 2]]
        area2 = ((b - a)[:, 0] * (c - a)[:, 1] - (c - a)[:, 0] * (b - a)[:, 1]).abs()
        scale = float((rest.max(0).values - rest.min(0).values).norm())
        if bool((area2 <= 1e-12 * max(scale, 1e-300) ** 2).any()):
            i = int(torch.nonzero(area2 <= 1e-12 * max(scale, 1e-300) ** 2)[0])
            raise InputError(f"faces[{i}]: degenerate (zero-area) triangle {f[i].tolist()} in the rest mesh")
        if weights is None:
            w = torch.ones(T, dtype=torch.float64)
        else:
            w = as_tensor(weights, "weights", dtype=torch.float64)
            check_shape(w, "weights", (T,))
            check_finite(w, "weights")
            if bool((w <= 0).any()):
                raise InputError(f"weights: expected positive rigidity per triangle, got minimum {float(w.min())}")
        hidx, hw = as_barycentric(handles, f, V)
        K = hidx.shape[0]
        if K == 0:
            raise InputError("handles: expected at least one handle, got none")
        self.rest_vertices, self.faces, self.weights = rest, f, w
        self.handles = handles
        self.n_handles, self.dtype = K, dtype
        self._hidx, self._hw = hidx, hw
        self.rest_handles = (rest[hidx] * hw[..., None]).sum(1)  # (K, 2)
        self._translation_only = False
        spread = float((self.rest_handles - self.rest_handles.mean(0)).norm(dim=-1).max()) if K > 1 else 0.0
        if spread <= 1e-9 * scale:
            # one handle (or coincident ones) fixes only a translation: the mesh follows rigidly
            self._translation_only = True
            return

        C = constraint_matrix(handles, f, V)  # (K, V)
        fn = f.numpy()
        _check_components(fn, V, hidx.numpy(), hw.numpy(), self.rest_handles.numpy(), 1e-9 * scale)
        R1 = step_one_operator(rest, f, w.numpy())
        G = (R1.T @ R1).tocsc()
        C2 = sp.block_diag([C, C]).tocsc()  # (2K, 2V)
        Gr = (G + C2.T @ C2).tocsc()
        D = edge_operator(f, w.numpy(), V)

        H = (D.T @ D).tocsc()
        Hr = (H + C.T @ C).tocsc()
        try:
            lu1 = spla.splu(Gr)
            Y1 = lu1.solve(C2.T.toarray())  # (2V, 2K)
            S1 = C2 @ Y1
            Q1 = np.linalg.solve(S1.T, Y1.T).T  # Y1 S1^-1 (S1 symmetric)
            Hd = torch.from_numpy(Hr.toarray())
            L = torch.linalg.cholesky(Hd)
        except (RuntimeError, np.linalg.LinAlgError, torch.linalg.LinAlgError) as exc:
            raise ConvergenceError(f"ARAPDeformer: the constrained system is singular ({exc}); is the mesh "
                                   "connected, with a handle on every connected part?") from None
        self._lu2 = spla.splu(Hr)  # x = Hr^-1 b for small batches; same constrained solution as P, Q2
        self._C = C
        Hinv = torch.cholesky_solve(torch.eye(V, dtype=L.dtype), L)  # (cholesky_inverse is far slower on CPU)
        Ct = torch.from_numpy(C.T.toarray())
        Y2 = Hinv @ Ct  # (V, K)
        S2 = Ct.T @ Y2
        Q2 = torch.linalg.solve(S2, Y2.T).T  # (V, K)
        P = Hinv - Q2 @ Y2.T
        if not (np.isfinite(Q1).all() and bool(torch.isfinite(P).all())):
            raise ConvergenceError("ARAPDeformer: the constrained system is singular (non-finite solution); is the "
                                   "mesh connected, with a handle on every connected part?")
        self._Q1 = torch.from_numpy(Q1).to(dtype)
        self._P = P.to(dtype)
        self._Q2 = Q2.to(dtype)
        self._Q2_np = Q2.numpy()
        # (c, s) of each triangle's similarity fit, linear in step one's z = [x; y]: Mcs (2T x 2V)
        pcx, pcy, ex, ey = (t.numpy() for t in _rest_frames(rest, f))
        tt = np.repeat(np.arange(T), 3)
        fi = fn.ravel()
        Mcs = sp.csr_matrix((np.concatenate([pcx.ravel(), pcy.ravel(), pcx.ravel(), -pcy.ravel()]),
                             (np.concatenate([tt, tt, T + tt, T + tt]), np.concatenate([fi, V + fi, V + fi, fi]))),
                            shape=(2 * T, 2 * V))
        self._Mq_np = Mcs @ Q1  # (2T, 2K)
        self._Mq = torch.from_numpy(self._Mq_np).to(dtype)
        # D^T W f with f = (cos ex - sin ey, sin ex + cos ey): R (2V x 2T) acting on [cos; sin]
        wt = np.repeat(w.numpy(), 3)
        ex, ey, te = ex.ravel() * wt, ey.ravel() * wt, tt
        ei, ej = fn[:, [0, 1, 2]].ravel(), fn[:, [1, 2, 0]].ravel()  # the edges of edge_operator
        r_rows = np.concatenate([ej, ei, ej, ei, V + ej, V + ei, V + ej, V + ei])
        r_cols = np.concatenate([te, te, T + te, T + te, te, te, T + te, T + te])
        r_vals = np.concatenate([ex, -ex, -ey, ey, ey, -ey, ex, -ex])
        self._R_csr = sp.coo_matrix((r_vals, (r_rows, r_cols)), shape=(2 * V, 2 * T)).tocsr()
        R = self._R_csr.tocoo()
        self._R = torch.sparse_coo_tensor(torch.from_numpy(np.stack([R.row, R.col]).astype(np.int64)),
                                          torch.from_numpy(R.data), size=R.shape,
                                          check_invariants=True).to(dtype).coalesce()

    @property
    def n_vertices(self) -> int:
        return self.rest_vertices.shape[0]

    def _check_positions(self, handle_positions) -> tuple:
        q = as_tensor(handle_positions, "handle_positions")
        if not q.is_floating_point():
            q = q.to(torch.float64)
        q, unbatched = batchify(q, 2)
        check_shape(q, "handle_positions", ("B", self.n_handles, 2))
        check_finite(q, "handle_positions")
        return q, unbatched

    def solve_scale_free(self, handle_positions) -> torch.Tensor:
        """Step one only: the intermediate (rotation and uniform scale) mesh.

        Args:
            handle_positions: ``(K, 2)`` or ``(B, K, 2)``.

        Returns:
            ``(V, 2)`` or ``(B, V, 2)`` in the input's float dtype.
        """
        q, unbatched = self._check_positions(handle_positions)
        out = self._step_one(q.to(self.dtype)).to(q.dtype)
        return out[0] if unbatched else out

    def _step_one(self, q: torch.Tensor) -> torch.Tensor:
        B, V = q.shape[0], self.n_vertices
        if self._translation_only:
            return self._translate(q)
        z = self._Q1 @ torch.cat([q[..., 0].T, q[..., 1].T], 0)  # (2V, B): [x; y] per frame as columns
        return z.reshape(2, V, B).permute(2, 1, 0)

    def _translate(self, q: torch.Tensor) -> torch.Tensor:
        shift = (q - self.rest_handles.to(q.dtype)).mean(1, keepdim=True)
        return self.rest_vertices.to(q.dtype)[None] + shift

    def solve(self, handle_positions, return_intermediate: bool = False):
        """Deform the mesh so that the handles reach ``handle_positions``.

        Args:
            handle_positions: ``(K, 2)`` or ``(B, K, 2)`` (B frames solved at once).
            return_intermediate: also return step one's scale-free mesh.

        Returns:
            ``(V, 2)`` or ``(B, V, 2)`` deformed vertices (and the intermediate mesh, same shape, when
            ``return_intermediate``), in the input's float dtype.

        Convention: pixel coordinates, x right, y down.
        """
        q, unbatched = self._check_positions(handle_positions)
        qd = q.to(self.dtype)
        if self._translation_only:
            out = inter = self._translate(qd)
        else:
            qs = torch.cat([qd[..., 0].T, qd[..., 1].T], 0)  # (2K, B): [x; y] per frame as columns
            V = self.n_vertices
            out = self._step_two(qs).reshape(V, 2, -1).permute(2, 0, 1)
            inter = self._step_one(qd) if return_intermediate else out
        out, inter = out.to(q.dtype), inter.to(q.dtype)
        if unbatched:
            out, inter = out[0], inter[0]
        return (out, inter) if return_intermediate else out

    def _step_two(self, qs: torch.Tensor) -> torch.Tensor:
        """Step two from stacked handle columns ``qs = [qx; qy] (2K, B)``; returns ``(V, 2B)`` ``[x | y]``.

        The triangle fit needs only ``(c, s) = Mcs z1 = (Mcs Q1) qs`` (precomputed ``2T x 2K``), and the
        right-hand side ``D^T W f`` is linear in the fitted rotations' ``(cos, sin)``, so neither the
        intermediate mesh nor the fitted edges are formed.
        """
        B, V, K, T = qs.shape[1], self.n_vertices, self.n_handles, self.faces.shape[0]
        if 2 * B <= _SPARSE_COLUMNS:
            # few frames: in numpy/scipy (sparse products and triangular solves), which beats torch's sparse
            # kernels, streaming the dense V x V operator, and intra-op threading of tiny operations
            qn = qs.to(torch.float64).numpy()
            cs = self._Mq_np @ qn
            c, s = cs[:T], cs[T:]
            n = np.sqrt(c * c + s * s)
            ok = n > 0
            nn = np.where(ok, n, 1.0)
            cos, sin = np.where(ok, c / nn, 1.0), np.where(ok, s / nn, 0.0)  # collapsed: keep the rest angle
            r = self._R_csr @ np.concatenate([cos, sin], 0)  # (2V, B)
            x = self._lu2.solve(np.ascontiguousarray(np.concatenate([r[:V], r[V:]], 1)))  # (V, 2B)
            qk = np.concatenate([qn[:K], qn[K:]], 1)
            return torch.from_numpy(x - self._Q2_np @ (self._C @ x - qk)).to(qs.dtype)
        cs = self._Mq @ qs  # (2T, B)
        c, s = cs[:T], cs[T:]
        n = torch.sqrt(c * c + s * s)
        ok = n > 0
        cos = torch.where(ok, c / n.clamp_min(1e-300), torch.ones_like(c))  # collapsed: keep the rest angle
        sin = torch.where(ok, s / n.clamp_min(1e-300), torch.zeros_like(s))
        qk = torch.cat([qs[:K], qs[K:]], 1)  # (K, 2B)
        rhs = torch.sparse.mm(self._R, torch.cat([cos, sin], 0))  # (2V, B) = [D^T W fx; D^T W fy]
        rhs = torch.cat([rhs[:V], rhs[V:]], 1)  # (V, 2B)
        return torch.addmm(self._Q2 @ qk, self._P, rhs)

    def energies(self, vertices, intermediate) -> tuple:
        """``(E1 of intermediate, E2 of vertices)`` per frame, with this deformer's weights.

        Args:
            vertices: ``(B, V, 2)`` final result.
            intermediate: ``(B, V, 2)`` step-one result.
        """
        fe = fitted_edges(intermediate.to(torch.float64), self.rest_vertices, self.faces)
        return (scale_free_energy(intermediate, self.rest_vertices, self.faces, self.weights),
                scale_adjust_energy(vertices, fe, self.faces, self.weights))
