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
solution minimises ``|W^1/2 (D v - f)|^2`` with the handles fixed: handles on vertices are eliminated
(``H_ff x_f = D^T W f - H_fh q``), barycentric ones corrected (``x - Q2 (C x - q)`` with ``x = Hr^-1 D^T W f``,
``Hr = D^T W D + C^T C``, ``Q2`` ``V x K``): one solve of a supernodal Cholesky factor (minimum-degree
ordering) for all frames of a clip at once.

Refinement (Sorkine and Alexa 2007): after the two-step result, local/global iterations on step two's
factored system, the local step a closed-form 2 x 2 polar decomposition per triangle and frame, the global
step one back-substitution for all frames; optionally Anderson-accelerated (safeguarded, so the energy never
rises). The iterations run as numba kernels over the frames (:mod:`._arap_kernels`), numpy where numba cannot
load. A flip guard re-solves a patch around the inverted triangles of the frames that keep some, with
those triangles stiffened and the rest of the mesh fixed, then lowers the energy again without inverting any.
"""
from __future__ import annotations

import copy
from typing import List, NamedTuple, Optional

import numpy as np
import torch

from ..core.checks import as_tensor, batchify, check_batched, check_finite, check_shape
from ..core.errors import ConvergenceError, InputError
from ..mesh2d.handles import Handles, as_barycentric, constraint_matrix
from . import _arap_kernels as _kernels
from .flip_guard import FlipGuard

DEFAULT_ITERATIONS = 10  # local/global refinement iterations after the two-step solution (see docs/retarget2d.md)
DEFAULT_FLIP_ROUNDS = 12  # flip guard: stiffening rounds on a frame that still holds inverted triangles
_AA_MEMORY = 5  # iterates remembered by the Anderson acceleration of the refinement
_CHUNK_FRAMES = 64  # frames refined together (more: the ring buffers, 10 V x frames doubles, leave the cache)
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


def _rotation_rhs_operator(rest: torch.Tensor, faces: torch.Tensor, weights: np.ndarray, V: int):
    """Sparse ``(2V, 2T)``: ``D^T W f`` (step two's right-hand side) from the rotations' ``[cos; sin]``,
    with ``f = (cos ex - sin ey, sin ex + cos ey)`` the rotated rest edges; ``weights`` per triangle ``(T,)``
    or per edge ``(3T,)``."""
    import scipy.sparse as sp
    fn = faces.numpy()
    T = fn.shape[0]
    _, _, ex, ey = (t.numpy() for t in _rest_frames(rest, faces))
    wt = np.asarray(weights, dtype=np.float64)
    wt = wt if wt.shape[0] == 3 * T else np.repeat(wt, 3)  # per edge, or per triangle
    ex, ey, te = ex.ravel() * wt, ey.ravel() * wt, np.repeat(np.arange(T), 3)
    ei, ej = fn[:, [0, 1, 2]].ravel(), fn[:, [1, 2, 0]].ravel()  # the edges of edge_operator
    r_rows = np.concatenate([ej, ei, ej, ei, V + ej, V + ei, V + ej, V + ei])
    r_cols = np.concatenate([te, te, T + te, T + te, te, te, T + te, T + te])
    r_vals = np.concatenate([ex, -ex, -ey, ey, ey, -ey, ex, -ex])
    return sp.coo_matrix((r_vals, (r_rows, r_cols)), shape=(2 * V, 2 * T)).tocsr()


class _SparseCholesky:
    """``A^-1 R`` for many right-hand sides: the supernodal Cholesky factor of the package
    (:mod:`torchretarget.transfer._cholesky`, numba) after a minimum-degree ordering, whose factor holds
    22k entries on char1 where the reverse Cuthill-McKee band it replaced held 574k; its solve takes all
    frames' columns at once (:class:`~torchretarget.transfer._sparse.SPDFactor`: SuperLU where numba cannot
    load or the matrix is numerically not positive definite).
    """

    def __init__(self, A, what: str):
        import scipy.sparse as sp
        from ..transfer._sparse import SPDFactor
        self._factor = SPDFactor(sp.csr_matrix(A), what=what)

    def solve(self, R: np.ndarray) -> np.ndarray:
        """``A^-1 R`` for ``R (n, m)``, float64; the columns shared by the threads (the solve releases the GIL)."""
        if not _kernels.available() or _kernels.split_count(R.shape[1]) == 1:
            return self._factor.solve(R)
        out = np.empty(R.shape)
        _kernels.run_split(self._solve_columns, R.shape[1], R, out)
        return out

    def _solve_columns(self, R: np.ndarray, out: np.ndarray, b0: int, b1: int) -> None:
        out[:, b0:b1] = self._factor.solve(R[:, b0:b1])

    @property
    def cholesky(self):
        """The numba factor (its ordering and in-place ordered solve), None where SuperLU factored."""
        return self._factor.cholesky


class _HandleSystem:
    """The global step's constrained least squares for many frames' columns: ``min_x x^T A x - 2 b^T x``
    subject to the handles ``C x = q``.

    Vertex handles are eliminated: their rows are ``q``, and the free vertices solve
    ``A_ff x_f = b_f - A_fh q`` (one factor, nothing after the solve). Barycentric handles keep the
    correction: ``x = Ar^-1 b - Q (C Ar^-1 b - q)`` with ``Ar = A + C^T C`` and ``Q = Ar^-1 C^T (C Ar^-1 C^T)^-1``
    (``V x K``, dense). Both give the same constrained minimiser (the vertex path is 0.4 ms per global step
    cheaper on char1's 48 frames: no ``V x K x frames`` product).
    """

    def __init__(self, A, C, vertices: Optional[np.ndarray], what: str):
        import scipy.sparse as sp
        A = sp.csr_matrix(A)
        V = A.shape[0]
        self._C = C
        self._handles = vertices
        self.order = None  # vertex handles and a numba factor: the vertex order of :meth:`ordered_solver`
        if vertices is not None:
            free = np.ones(V, dtype=bool)
            free[vertices] = False
            self._free = np.nonzero(free)[0]
            self._Afh = A[self._free][:, vertices].tocsr()
            self._factor = _SparseCholesky(A[self._free][:, self._free], what)
            self._Q = None
            chol = self._factor.cholesky
            if chol is not None:  # the solve order: the free vertices in the factor's ordering, then the handles
                self.order = np.concatenate([self._free[chol.perm], vertices])
                self._Afh_ordered = self._Afh[chol.perm].tocsr()
        else:
            self._factor = _SparseCholesky(A + C.T @ C, what)
            Y = self._factor.solve(C.T.toarray())  # (V, K)
            self._Q = np.linalg.solve(C @ Y, Y.T).T  # Y S^-1 (S = C Y symmetric)
            if not np.isfinite(self._Q).all():
                raise ConvergenceError(f"{what}: singular (non-finite handle correction)")

    def solve(self, rhs: np.ndarray, qk: np.ndarray) -> np.ndarray:
        """``x (V, m)`` for right-hand sides ``b = rhs (V, m)`` and handle targets ``qk (K, m)``."""
        if self._Q is None:
            x = np.empty(rhs.shape)
            x[self._free] = self._factor.solve(rhs[self._free] - self._Afh @ qk)
            x[self._handles] = qk
            return x
        x = self._factor.solve(rhs)
        if not _kernels.available():
            return x - _dot(self._Q, self._C @ x - qk)
        _kernels.run_split(_kernels.sub_product, x.shape[1], x, self._Q, self._C @ x - qk)
        return x

    def ordered_solver(self, qk: np.ndarray):
        """:meth:`solve` for the handle targets ``qk (K, m)``, in place on ``rhs (V, m)`` (C-contiguous) whose
        row ``r`` and the result's are vertex ``order[r]`` (only where :attr:`order` is set): the free rows
        are the factor's own, so no row is copied (the refinement keeps its mesh in this order), and the
        handles' share ``A_fh q`` is formed once for all of a clip's iterations."""
        nf = len(self._free)
        shift = self._Afh_ordered @ qk
        solve_ordered = self._factor.cholesky.solve_ordered

        def solve(rhs: np.ndarray) -> np.ndarray:
            b = rhs[:nf]
            b -= shift
            solve_ordered(b)
            rhs[nf:] = qk
            return rhs
        return solve


class ARAPSolution(NamedTuple):
    """What :meth:`ARAPDeformer.solve_report` returns.

    ``vertices`` ``(B, V, 2)`` (or ``(V, 2)``); ``energy`` ``(iterations + 1, B)`` float64: the refinement's
    energy ``sum_t w_t sum_edges |(v_j - v_i) - R_t (p_j - p_i)|^2`` (pixels squared) of the two-step result
    (row 0) and after each iteration (non-increasing); ``flipped`` ``(B,)`` inverted triangles per frame at
    the end, ``flipped_before_guard`` before the flip guard's extra iterations; ``guarded_frames`` the frames
    the guard iterated on, ``unresolved_frames`` those still inverted after it. ``vertices`` are on the
    input's device; the report's tensors on the CPU, where the solve ran.
    """

    vertices: torch.Tensor
    energy: torch.Tensor
    flipped: torch.Tensor
    flipped_before_guard: torch.Tensor
    guarded_frames: List[int]
    unresolved_frames: List[int]


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` through torch: numpy's OpenBLAS threads busy-wait on a shared machine (10-20x slower there
    for these thin products), torch's honour ``OMP_WAIT_POLICY``."""
    return (torch.from_numpy(a) @ torch.from_numpy(np.ascontiguousarray(b))).numpy()


def _anderson_update(g_new, x_new, g, f, dG, dF, slot: int, used: int) -> tuple:
    """After a global step: ``f_new = g_new - x_new`` (the residual), ``dG[slot] = g_new - g`` and
    ``dF[slot] = f_new - f`` in place, and per frame ``b`` the dots ``dF[i, :, b] . f_new[:, b]`` (``i < used``)
    and ``|dF[slot, :, b]|^2``: ``(f_new, dots (B, used), sq (B,))`` (compiled: one pass,
    :func:`._arap_kernels.anderson_update`)."""
    if not _kernels.available():
        f_new = g_new - x_new
        np.subtract(g_new, g, out=dG[slot])
        np.subtract(f_new, f, out=dF[slot])
        return f_new, np.einsum("ivb,vb->bi", dF[:used], f_new), np.einsum("vb,vb->b", dF[slot], dF[slot])
    B = g_new.shape[1]
    f_new, out, sq = np.empty(g_new.shape), np.empty((B, used)), np.empty(B)
    _kernels.run_split(_kernels.anderson_update, B, g_new, x_new, g, f, dG, dF, slot, used, f_new, out, sq)
    return f_new, out, sq


def _combine(g: np.ndarray, D: np.ndarray, used: int, gamma: np.ndarray) -> np.ndarray:
    """Anderson's extrapolation ``g - sum_i gamma[:, i] D[i]`` per frame column."""
    if not _kernels.available():
        return g - np.einsum("ivb,bi->vb", D[:used], gamma)
    out = np.empty_like(g)
    _kernels.run_split(_kernels.combine, g.shape[1], np.ascontiguousarray(g), D, used, np.ascontiguousarray(gamma.T),
                       out)
    return out


def _count(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise InputError(f"{name}: expected an integer >= 0, got {value!r}")
    return int(value)


def _stack_xy(X: np.ndarray) -> np.ndarray:
    """``[x | y] (V, 2B)`` -> ``[x; y] (2V, B)``."""
    B = X.shape[1] // 2
    return np.concatenate([X[:, :B], X[:, B:]], 0)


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


def _on_cpu(t: torch.Tensor, name: str) -> torch.Tensor:
    """``t`` on the CPU, where the deformer's scipy factors are; a meta tensor (no values) is refused."""
    if t.device.type == "meta":
        raise InputError(f"{name}: ARAPDeformer solves on the CPU (scipy factors its systems) and needs values, "
                         "got a meta tensor")
    return t.cpu()


class ARAPDeformer:
    """Igarashi et al.'s two-step as-rigid-as-possible deformer, factored once, solved per frame.

    Args:
        rest_vertices: ``(V, 2)`` rest mesh.
        faces: ``(T, 3)`` int64 triangles (either orientation).
        handles: ``(K,)`` int64 vertex indices or :class:`~torchretarget.mesh2d.handles.BarycentricHandles`.
        weights: optional ``(T,)`` positive per-triangle rigidity (larger = stiffer), default 1.
        dtype: precision of step one's dense operator (float64 by default; step two, the refinement and the
            sparse factors run in float64).
        iterations: local/global refinement iterations after the two-step closed form (Sorkine and Alexa
            2007 on step two's factored system); 0 gives Igarashi et al.'s closed form alone.
        flip_rounds: flip-guard rounds (stiffen the inverted triangles and their neighbours, re-solve) on the
            frames that still hold inverted triangles.
        acceleration: "anderson" (default: safeguarded Anderson acceleration of the iterations) or "none".
        energy: what the refinement minimises: "area" (default), ``sum_t w_t area_t |J_t - R_t|^2`` (per-edge
            cotangent weights: the measured distortion) on a second factorisation built here; "edges", step
            two's uniform edge energy on step two's own factorisation (cheaper setup, higher distortion).

    Convention: pixel coordinates, x right, y down.

    Example:
        >>> arap = ARAPDeformer(mesh.vertices, mesh.faces, handles)  # doctest: +SKIP
        >>> verts = arap.solve(handle_paths)  # (F, K, 2) -> (F, V, 2)  # doctest: +SKIP
    """

    def __init__(self, rest_vertices, faces, handles: Handles, weights=None, dtype: torch.dtype = torch.float64,
                 iterations: int = DEFAULT_ITERATIONS, flip_rounds: int = DEFAULT_FLIP_ROUNDS,
                 acceleration: str = "anderson", energy: str = "area"):
        import scipy.sparse as sp
        import scipy.sparse.linalg as spla

        # scipy factors the systems: the deformer's data lives on the CPU (solve's outputs follow the input)
        rest = _on_cpu(as_tensor(rest_vertices, "rest_vertices", dtype=torch.float64), "rest_vertices")
        V = check_shape(rest, "rest_vertices", ("V", 2))["V"]
        check_finite(rest, "rest_vertices")
        f = _on_cpu(as_tensor(faces, "faces"), "faces")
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
            w = _on_cpu(as_tensor(weights, "weights", dtype=torch.float64), "weights")
            check_shape(w, "weights", (T,))
            check_finite(w, "weights")
            if bool((w <= 0).any()):
                raise InputError(f"weights: expected positive rigidity per triangle, got minimum {float(w.min())}")
        hidx, hw = as_barycentric(handles, f, V)
        hidx, hw = hidx.cpu(), hw.cpu()
        K = hidx.shape[0]
        if K == 0:
            raise InputError("handles: expected at least one handle, got none")
        self.rest_vertices, self.faces, self.weights = rest, f, w
        self.iterations = _count(iterations, "iterations")
        self.flip_rounds = _count(flip_rounds, "flip_rounds")
        if acceleration not in ("anderson", "none"):
            raise InputError(f"acceleration: expected 'anderson' or 'none', got {acceleration!r}")
        self.acceleration = acceleration
        if energy not in ("edges", "area"):
            raise InputError(f"energy: expected 'edges' or 'area', got {energy!r}")
        self.energy = energy
        self._faces_np = f.numpy()
        self._rest_sign = np.sign(((b - a)[:, 0] * (c - a)[:, 1] - (c - a)[:, 0] * (b - a)[:, 1]).numpy())
        self.handles = handles
        self.n_handles, self.dtype = K, dtype
        self._hidx, self._hw = hidx, hw
        self.rest_handles = (rest[hidx] * hw[..., None]).sum(1)  # (K, 2)
        self._cpu = (rest, f, self.rest_handles)  # what the solves read, wherever to() puts the exposed copies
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
        hv = hidx[:, 0].numpy()
        # handles on vertices (weight 1 on one corner, exactly 0 on the others: [1, w, -w] sums to 1 too but is
        # not a vertex) are eliminated from the global steps' systems
        on_vertex = bool((hw[:, 0] == 1).all()) and bool((hw[:, 1:] == 0).all())
        vertex_handles = hv if on_vertex and len(np.unique(hv)) == K else None
        self._vertex_handles = vertex_handles
        try:
            lu1 = spla.splu(Gr)
            Y1 = lu1.solve(C2.T.toarray())  # (2V, 2K)
            S1 = C2 @ Y1
            Q1 = np.linalg.solve(S1.T, Y1.T).T  # Y1 S1^-1 (S1 symmetric)
            two = _HandleSystem(H, C, vertex_handles, "ARAPDeformer: the constrained system")  # all frames at once
        except (RuntimeError, ConvergenceError, np.linalg.LinAlgError, torch.linalg.LinAlgError) as exc:
            raise ConvergenceError(f"ARAPDeformer: the constrained system is singular ({exc}); is the mesh "
                                   "connected, with a handle on every connected part?") from None
        self._C = C
        if not np.isfinite(Q1).all():
            raise ConvergenceError("ARAPDeformer: the constrained system is singular (non-finite solution); is the "
                                   "mesh connected, with a handle on every connected part?")
        self._Q1 = torch.from_numpy(Q1).to(dtype)
        self._Q1_np = Q1
        # (c, s) of each triangle's similarity fit, linear in step one's z = [x; y]: Mcs (2T x 2V)
        pcx, pcy, ex, ey = (t.numpy() for t in _rest_frames(rest, f))
        tt = np.repeat(np.arange(T), 3)
        fi = fn.ravel()
        Mcs = sp.csr_matrix((np.concatenate([pcx.ravel(), pcy.ravel(), pcx.ravel(), -pcy.ravel()]),
                             (np.concatenate([tt, tt, T + tt, T + tt]), np.concatenate([fi, V + fi, V + fi, fi]))),
                            shape=(2 * T, 2 * V))
        self._Mq_np = Mcs @ Q1  # (2T, 2K)
        self._R_csr = _rotation_rhs_operator(rest, f, w.numpy(), V)
        self._two_step_system = (self._R_csr, two)
        # the refinement's per-edge weights: the rigidity (edges), or the rigidity times half the cotangent of
        # the opposite angle (area), whose edge energy is exactly sum_t w_t area_t |J_t - R_t|^2
        _, _, rex, rey = (t.numpy() for t in _rest_frames(rest, f))
        rex, rey = rex.ravel(), rey.ravel()
        we = np.repeat(w.numpy(), 3)
        if energy == "area":
            tri = rest[f].numpy()  # (T, 3, 2); edge n = corner n -> corner n + 1, opposite corner n + 2
            a = tri - tri[:, [2, 0, 1]]
            b = tri[:, [1, 2, 0]] - tri[:, [2, 0, 1]]
            cot = (a * b).sum(-1) / np.abs(a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0])
            we = we * 0.5 * cot.ravel()
        D0 = edge_operator(f, None, V).tocsr()
        S3 = sp.csr_matrix((np.ones(3 * T), (tt, np.arange(3 * T))), shape=(T, 3 * T))
        cx, cy = S3 @ sp.diags(we * rex) @ D0, S3 @ sp.diags(we * rey) @ D0
        self._Mref = sp.bmat([[cx, cy], [-cy, cx]]).tocsr()  # (2T, 2V): sum_e w_e (d.e, e x d)
        self._D0, self._we, self._rex, self._rey = D0, we, rex, rey
        self._handle_vertex = np.zeros(V, dtype=bool)  # vertices a handle constraint touches (the guard pins them)
        self._handle_vertex[np.unique(C.nonzero()[1])] = True
        self._guard = FlipGuard(fn, self._rest_sign, we, rex, rey, self._handle_vertex, area2.numpy())
        self._L = (D0.T @ sp.diags(we) @ D0).tocsr()  # the refinement's weighted Laplacian (its energy)
        self._rest_edge_energy = float((we * (rex * rex + rey * rey)).sum())
        # the local step's corner vectors w_{n-1} e_{n-1} - w_n e_n (T, 3, 2): (c, s) and D^T W f are linear in them
        wex = np.stack([we * rex, we * rey], -1).reshape(T, 3, 2)
        self._corner = np.ascontiguousarray(wex[:, [2, 0, 1]] - wex)
        self._refine_cache = None if energy == "area" else self._two_step_system  # built on first use
        self._order_cache = None

    @property
    def _refine_system(self) -> tuple:
        """``(R, _HandleSystem)`` of the refinement's global step (the area system is factored on first use)."""
        if self._refine_cache is None:
            import scipy.sparse as sp
            D0, we, C = self._D0, self._we, self._C
            try:
                system = _HandleSystem(D0.T @ sp.diags(we) @ D0, C, self._vertex_handles,
                                       "ARAPDeformer: the area-weighted system")
            except (RuntimeError, ConvergenceError, np.linalg.LinAlgError) as exc:
                raise ConvergenceError(f"ARAPDeformer: the area-weighted system is singular ({exc})") from None
            R = _rotation_rhs_operator(self._cpu[0], self._cpu[1], we, self.n_vertices)
            self._refine_cache = (R, system)
        return self._refine_cache

    @property
    def n_vertices(self) -> int:
        return self.rest_vertices.shape[0]

    def _check_positions(self, handle_positions) -> tuple:
        """``(q on the CPU, unbatched, the input's device)``: the solves run on the CPU (scipy's factors)."""
        q = as_tensor(handle_positions, "handle_positions")
        device = q.device
        q = _on_cpu(q, "handle_positions")
        if not q.is_floating_point():
            q = q.to(torch.float64)
        q, _, unbatched = check_batched(q, "handle_positions", (self.n_handles, 2))
        check_finite(q, "handle_positions")
        return q, unbatched, device

    def to(self, device=None) -> "ARAPDeformer":
        """This deformer with ``rest_vertices``, ``faces``, ``weights`` and ``rest_handles`` on ``device``.

        pytorch3d's ``Meshes.to`` semantics: ``self`` when they are there already, else a shallow copy (the
        factorisations are shared, not copied). The solves run on the CPU either way (scipy factors the
        systems); :meth:`solve` returns on the device of its input, whatever this deformer's device.
        """
        device = torch.device(device) if device is not None else self.rest_vertices.device
        if self.rest_vertices.device == device:
            return self
        other = copy.copy(self)
        for name in ("rest_vertices", "faces", "weights", "rest_handles"):
            setattr(other, name, getattr(self, name).to(device))
        return other

    @property
    def device(self) -> torch.device:
        """Where :attr:`rest_vertices` and the other exposed tensors live (the solves: the CPU)."""
        return self.rest_vertices.device

    def solve_scale_free(self, handle_positions) -> torch.Tensor:
        """Step one only: the intermediate (rotation and uniform scale) mesh.

        Args:
            handle_positions: ``(K, 2)`` or ``(B, K, 2)``.

        Returns:
            ``(V, 2)`` or ``(B, V, 2)`` in the input's float dtype, on its device.
        """
        q, unbatched, device = self._check_positions(handle_positions)
        out = self._step_one(q.to(self.dtype)).to(device=device, dtype=q.dtype)
        return out[0] if unbatched else out

    def _step_one(self, q: torch.Tensor) -> torch.Tensor:
        B, V = q.shape[0], self.n_vertices
        if self._translation_only:
            return self._translate(q)
        z = self._Q1 @ torch.cat([q[..., 0].T, q[..., 1].T], 0)  # (2V, B): [x; y] per frame as columns
        return z.reshape(2, V, B).permute(2, 1, 0)

    def _translate(self, q: torch.Tensor) -> torch.Tensor:
        rest, _, rest_handles = self._cpu
        shift = (q - rest_handles.to(q.dtype)).mean(1, keepdim=True)
        return rest.to(q.dtype)[None] + shift

    def solve(self, handle_positions, return_intermediate: bool = False, iterations: Optional[int] = None):
        """Deform the mesh so that the handles reach ``handle_positions``.

        Args:
            handle_positions: ``(K, 2)`` or ``(B, K, 2)`` (B frames solved at once).
            return_intermediate: also return step one's scale-free mesh.
            iterations: local/global refinement iterations after the two-step solution (default: the
                deformer's ``iterations``; 0 is Igarashi et al.'s closed form).

        Returns:
            ``(V, 2)`` or ``(B, V, 2)`` deformed vertices (and the intermediate mesh, same shape, when
            ``return_intermediate``), in the input's float dtype, on its device (computed on the CPU).

        Convention: pixel coordinates, x right, y down.
        """
        sol = self.solve_report(handle_positions, iterations=iterations, _report=False)
        if not return_intermediate:
            return sol.vertices
        q, unbatched, device = self._check_positions(handle_positions)
        inter = self._step_one(q.to(self.dtype)).to(device=device, dtype=q.dtype)
        return sol.vertices, (inter[0] if unbatched else inter)

    def solve_report(self, handle_positions, iterations: Optional[int] = None,
                     flip_rounds: Optional[int] = None, acceleration: Optional[str] = None,
                     _report: bool = True) -> "ARAPSolution":
        """:meth:`solve` with what the refinement did: energy per iteration and the flip guard's work.

        The two-step closed form is refined by Sorkine and Alexa's local/global iterations on step two's
        factored system: the local step fits every triangle's rotation to the current mesh (closed-form
        2 x 2 polar decomposition, all frames at once), the global step solves
        ``min_v sum_t w_t sum_edges |(v_j - v_i) - R_t (p_j - p_i)|^2`` with the handles fixed (one
        back-substitution for all frames). Each iteration lowers that energy. Frames that still hold
        inverted triangles are then iterated alone, up to ``flip_rounds`` more times.

        Args:
            handle_positions: ``(K, 2)`` or ``(B, K, 2)``.
            iterations: refinement iterations (default: the deformer's ``iterations``), >= 0.
            flip_rounds: flip-guard rounds on frames with inverted triangles (default: the deformer's).
            acceleration: ``"anderson"`` or ``"none"`` (default: the deformer's).

        Returns:
            :class:`ARAPSolution`.
        """
        q, unbatched, device = self._check_positions(handle_positions)
        n_it = self.iterations if iterations is None else _count(iterations, "iterations")
        n_flip = self.flip_rounds if flip_rounds is None else _count(flip_rounds, "flip_rounds")
        qd = q.to(self.dtype)
        B = q.shape[0]
        if self._translation_only:
            out = self._translate(qd).to(device=device, dtype=q.dtype)
            z = torch.zeros(1, B, dtype=torch.float64)
            return ARAPSolution(out[0] if unbatched else out, z, torch.zeros(B, dtype=torch.int64),
                                torch.zeros(B, dtype=torch.int64), [], [])
        acc = self.acceleration if acceleration is None else acceleration
        if acc not in ("anderson", "none"):
            raise InputError(f"acceleration: expected 'anderson' or 'none', got {acc!r}")
        qn = torch.cat([qd[..., 0].T, qd[..., 1].T], 0).to(torch.float64).numpy()  # (2K, B) [x; y] columns
        X, energy = np.empty((self.n_vertices, 2 * B)), np.empty((n_it + 1, B))
        cs = _dot(self._Mq_np, qn)  # step one's similarity fits (c, s) (2T, B), one product for all frames
        if n_it > 0:
            self._refine_system  # factored here (first use), not by the threads

        def frames(p0: int, p1: int) -> None:  # frames are independent: chunks keep the iterations' data in cache
            for b0 in range(p0, p1, _CHUNK_FRAMES):
                b1 = min(p1, b0 + _CHUNK_FRAMES)
                Xc, energy[:, b0:b1] = self._two_step_and_refine(cs[:, b0:b1], qn[:, b0:b1], n_it, acc)
                X[:, b0:b1], X[:, B + b0:B + b1] = Xc[:, :b1 - b0], Xc[:, b1 - b0:]

        if _kernels.available():
            _kernels.run_parts(frames, B)  # one range of frames per thread
        else:
            frames(0, B)
        flips = self._flips(X) if (_report or n_flip > 0) else np.zeros(B, dtype=np.int64)
        flips_before = flips.copy()
        guarded = [int(b) for b in np.nonzero(flips)[0]]
        if n_flip > 0 and guarded:  # all guarded frames at once: (G, V, 2)
            cols = guarded + [B + b for b in guarded]
            xg = self._guard.guard(np.stack([X[:, guarded], X[:, [B + b for b in guarded]]], -1).transpose(1, 0, 2),
                                   max(n_it, 1), n_flip)
            X[:, cols] = np.concatenate([xg[..., 0].T, xg[..., 1].T], 1)
            flips[guarded] = self._flips(X[:, cols])  # the other frames are unchanged
        out = torch.from_numpy(np.stack([X[:, :B], X[:, B:]], -1).transpose(1, 0, 2).copy()).to(device=device,
                                                                                             dtype=q.dtype)
        sol = ARAPSolution(out[0] if unbatched else out, torch.from_numpy(energy),
                           torch.from_numpy(flips), torch.from_numpy(flips_before), guarded,
                           [int(b) for b in np.nonzero(flips)[0]])
        return sol

    def _two_step_and_refine(self, cs: np.ndarray, qn: np.ndarray, iterations: int, acceleration: str) -> tuple:
        """Step two's closed form for handle targets ``qn (2K, B)`` (``[x; y]`` columns) and step one's
        similarity fits ``cs (2T, B)``, then the refinement: ``(X (V, 2B), energy (iterations + 1, B))``."""
        K, two = self.n_handles, self._two_step_system
        qk = np.concatenate([qn[:K], qn[K:]], 1)  # (K, 2B)
        X = self._global(self._rotation_rhs(*self._rotations(cs), two[0]), qk, two)
        if iterations == 0:  # no refinement: its (area) system and solve order are not built
            return X, self._local(X, False)[0][None]
        order, faces = self._solve_order()
        if order is None:
            X, energy = self._refine(X, qk, iterations, acceleration)
            return X, np.stack(energy)
        Xo, energy = self._refine(np.ascontiguousarray(X[order]), qk, iterations, acceleration, faces)
        X[order] = Xo  # back to the mesh's vertex order
        if not np.isfinite(energy[-1]).all():  # the ordered solve skips the factor's own check
            raise ConvergenceError("ARAPDeformer: the refinement produced non-finite values; the system is "
                                   "ill-conditioned")
        return X, np.stack(energy)

    def _solve_order(self) -> tuple:
        """``(order, faces)``: the refinement keeps its mesh with row ``r`` = vertex ``order[r]`` (the global
        step's factor's own ordering, handles last: no row is copied around its solves), ``faces`` renumbered
        to it; ``(None, None)`` where that path is missing (numba absent, barycentric handles, SuperLU's
        factor)."""
        if not _kernels.available():
            return None, None
        if self._order_cache is None:
            order = self._refine_system[1].order
            if order is None:
                self._order_cache = (None, None)
            else:
                pos = np.empty(len(order), dtype=np.int64)
                pos[order] = np.arange(len(order))
                self._order_cache = (order, np.ascontiguousarray(pos[self._faces_np]))
        return self._order_cache

    def _local(self, X: np.ndarray, with_rhs: bool = True, faces: Optional[np.ndarray] = None) -> tuple:
        """Local step: ``(energy (B,), rhs (V, 2B) or None)`` of the best rotations for ``X (V, 2B)``.

        With ``(c, s) = sum_e w_e (d.e, e x d)`` the best rotation's ``sum_e w_e |d - R e|^2`` is
        ``sum w |d|^2 + sum w |e|^2 - 2 |(c, s)|`` per triangle, so the energy needs no fitted edges; ``rhs``
        is the global step's ``D^T W f`` for those rotations (compiled: :func:`._arap_kernels.local_pass`;
        scipy sparse products where numba cannot load). ``faces``: renumbered to ``X``'s row order
        (:meth:`_solve_order`; compiled path only), default the mesh's.
        """
        B = X.shape[1] // 2
        if _kernels.available():
            faces = self._faces_np if faces is None else faces
            d2, nrm = np.empty(B), np.empty(B)
            rhs = np.empty(X.shape) if with_rhs else np.empty((0, 0))
            _kernels.run_split(_kernels.local_pass, B, np.ascontiguousarray(X), faces, self._corner, self._we,
                               with_rhs, rhs, d2, nrm)
            e = d2 + self._rest_edge_energy - 2.0 * nrm
        else:
            cos, sin, norm = self._rotations(self._Mref @ _stack_xy(X), with_norm=True)
            d2 = np.einsum("vb,vb->b", X, self._L @ X)
            e = d2[:B] + d2[B:] + self._rest_edge_energy - 2.0 * norm.sum(0)
            rhs = self._rotation_rhs(cos, sin, self._refine_system[0]) if with_rhs else None
        return np.maximum(e, 0.0), (rhs if with_rhs else None)

    def _refine(self, X: np.ndarray, qk: np.ndarray, iterations: int, acceleration: str,
                faces: Optional[np.ndarray] = None) -> tuple:
        """Local/global iterations from ``X (V, 2B)``; returns ``(X, energies (iterations + 1) x (B,))``.
        With ``faces`` (:meth:`_solve_order`'s), ``X`` is in the solve order and every global step in place.

        ``acceleration="anderson"``: Anderson acceleration of the fixed-point map (memory ``_AA_MEMORY``,
        per frame), safeguarded as Peng et al. 2018 do: the extrapolated mesh is kept only where its
        energy is below the previous iterate's, else the plain local/global step is taken, so the energy
        still never rises. The handles stay exact (every extrapolation combines constrained solutions).
        """
        V, B = X.shape[0], X.shape[1] // 2
        system = self._refine_system[1]
        local = lambda A, with_rhs: self._local(A, with_rhs, faces)
        # rhs -> the constrained fit
        solve = (lambda r: system.solve(r, qk)) if faces is None else system.ordered_solver(qk)
        e, rhs = local(X, iterations > 0)
        energy = [e]
        if iterations == 0:
            return X, energy
        flat = lambda A: A.reshape(V, 2, B).reshape(2 * V, B)  # per-frame column vectors
        unflat = lambda A: A.reshape(V, 2, B).reshape(V, 2 * B)
        G = solve(rhs)
        if acceleration != "anderson":
            for n in range(iterations):
                X = G
                e, rhs = local(X, n + 1 < iterations)
                energy.append(e)
                if n + 1 < iterations:
                    G = solve(rhs)
            return X, energy
        x, g = flat(X), flat(G)
        f = g - x
        m = _AA_MEMORY
        dF, dG = np.empty((m, 2 * V, B)), np.empty((m, 2 * V, B))  # ring buffers of the differences
        gram = np.zeros((B, m, m))  # per frame, kept up to date one row at a time
        dots = np.zeros((B, m))  # per frame, dF[i] . f: the least-squares right-hand side, and the Gram rows' source
        used = 0
        for n in range(iterations):
            last = n + 1 == iterations  # the last iterate is returned; its global step would only feed the next
            if used:
                sub = gram[:, :used, :used]
                reg = 1e-10 * np.trace(sub, axis1=1, axis2=2)[:, None, None] + 1e-300
                gamma = np.linalg.solve(sub + reg * np.eye(used)[None], dots[:, :used, None])[..., 0]
                x_new = _combine(g, dG, used, gamma)  # g - sum_i gamma_i dG_i, (2V, B)
                e_new, r_new = local(unflat(x_new), not last)
                bad = ~(e_new <= e)  # the safeguard: fall back to the plain step there
                if bad.any():
                    gb = g[:, bad]
                    x_new[:, bad] = gb
                    e_g, r_g = local(gb.reshape(V, 2 * int(bad.sum())), not last)
                    e_new[bad] = e_g
                    if not last:
                        r_new[:, np.concatenate([bad, bad])] = r_g
            else:
                x_new = g
                e_new, r_new = local(unflat(g), not last)
            if last:
                x, e = x_new, e_new
                energy.append(e)
                break
            g_new = flat(solve(r_new))
            slot = n % m
            used = min(used + 1, m)
            # one pass over the ring per iteration: dF[i] . dF[slot] = dF[i] . f_new - dF[i] . f (i != slot)
            f_new, new, sq = _anderson_update(g_new, x_new, g, f, dG, dF, slot, used)
            row = new - dots[:, :used]
            row[:, slot] = sq
            gram[:, slot, :used], gram[:, :used, slot] = row, row
            dots[:, :used] = new
            x, g, f, e = x_new, g_new, f_new, e_new
            energy.append(e)
        return unflat(x), energy

    def _rotations(self, cs: np.ndarray, with_norm: bool = False) -> tuple:
        """``(cos, sin) (T, B)`` of each triangle's best rotation from its ``(c, s)`` rows ``(2T, B)`` (and
        ``|(c, s)|`` with ``with_norm``).

        The nearest rotation of a 2 x 2 covariance ``[[a, b], [c, d]]`` has angle ``atan2(c - b, a + d)``:
        normalising ``(a + d, c - b)`` is the whole polar decomposition.
        """
        T = self.faces.shape[0]
        c, s = cs[:T], cs[T:]
        n = np.sqrt(c * c + s * s)  # (np.hypot's overflow care costs 10x; pixel-scale sums need none)
        ok = n > 0
        inv = 1.0 / np.where(ok, n, 1.0)
        cos, sin = c * inv, s * inv
        if not ok.all():
            cos[~ok] = 1.0  # collapsed: keep the rest angle
        return (cos, sin, n) if with_norm else (cos, sin)

    def _rotation_rhs(self, cos: np.ndarray, sin: np.ndarray, R) -> np.ndarray:
        """``D^T W f`` ``(V, 2B)`` ``[x | y]`` for the rotations ``(cos, sin) (T, B)`` (``R`` precomputed: the
        fitted edges are never formed)."""
        V = self.n_vertices
        r = R @ np.concatenate([cos, sin], 0)  # (2V, B) = [D^T W fx; D^T W fy]
        return np.concatenate([r[:V], r[V:]], 1)

    def _global(self, rhs: np.ndarray, qk: np.ndarray, system=None) -> np.ndarray:
        """The constrained least-squares fit of the mesh to the rotated rest edges: ``(V, 2B)`` ``[x | y]``.

        One solve of the factored system for all frames' columns (``rhs`` = ``D^T W f``), the handles at
        ``qk`` (:class:`_HandleSystem`).
        """
        return (self._refine_system if system is None else system)[1].solve(rhs, qk)

    def _flips(self, X: np.ndarray) -> np.ndarray:
        """``(B,)`` int64 inverted (or collapsed) triangles per frame, relative to the rest orientation."""
        B = X.shape[1] // 2
        if _kernels.available():
            out = np.empty(B, dtype=np.int64)
            _kernels.run_split(_kernels.count_flips, B, np.ascontiguousarray(X), self._faces_np, self._rest_sign, out)
            return out
        f = self._faces_np
        ax, ay = X[f[:, 0], :B], X[f[:, 0], B:]
        det = (X[f[:, 1], :B] - ax) * (X[f[:, 2], B:] - ay) - (X[f[:, 2], :B] - ax) * (X[f[:, 1], B:] - ay)
        return ((det * self._rest_sign[:, None]) <= 0).sum(0).astype(np.int64)

    def energies(self, vertices, intermediate) -> tuple:
        """``(E1 of intermediate, E2 of vertices)`` per frame, with this deformer's weights.

        Args:
            vertices: ``(B, V, 2)`` final result.
            intermediate: ``(B, V, 2)`` step-one result.
        """
        fe = fitted_edges(intermediate.to(torch.float64), self.rest_vertices, self.faces)
        return (scale_free_energy(intermediate, self.rest_vertices, self.faces, self.weights),
                scale_adjust_energy(vertices, fe, self.faces, self.weights))
