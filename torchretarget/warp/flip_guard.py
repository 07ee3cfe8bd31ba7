"""The ARAP refinement's flip guard, for all guarded frames of a clip at once.

On a frame that still holds inverted triangles after the refinement, each round multiplies the rigidity of
the inverted triangles and of those sharing a vertex with them by ``FLIP_STIFFENING`` (an inverted triangle
then costs more than a squashed one, so the stiffened region shrinks instead of folding) and iterates the
refinement's energy on a patch around them (``GUARD_RINGS`` vertex rings, the patches of earlier rounds
kept), the handles and every vertex that also belongs to a triangle outside the patch fixed where they are,
until the patch holds no inverted triangle. Frames the rounds leave inverted are retried with a gentler
stiffening (``RETRY_STIFFENING``) and more rounds. From a flip-free result a flip-free descent lowers the
unstiffened energy again (reweighted local/global steps cut before any triangle inverts, kept where the
energy falls), then a flip-free Newton descent on the energy plus a vanishing area barrier goes further
(issue 12: char6's large motion 0.293 -> 0.274 of the TPS baseline's energy).

Every frame has its own patch and stiffening, but the frames do not interact: the patches of all frames of
a round form one block-diagonal system, assembled and factored once per round (the descent refactors its
patches every step, as a banded Cholesky), and every local step runs on all of them at once, on the
patches' edges only. Per frame this is the same computation as guarding the
frames one by one (the per-frame assembly, factorisation and Python loop it replaced cost 96 % of a folding
clip's time).
"""
from __future__ import annotations

import numpy as np

from ..core.errors import InputError, warn
from ..core.jit import available, njit

FLIP_STIFFENING = 2.0  # factor applied per round to the rigidity of inverted triangles and their neighbours
RETRY_STIFFENING = 1.5  # the frames still inverted after the rounds: again from the start, this factor per round,
RETRY_ROUND_FACTOR = 2  # this many times the rounds,
RETRY_RINGS = (10, 6)  # and patches of these many rings, in turn (10 clears the wave onto char4 and costs less
# energy; 6 what 10 leaves on the zombie walk onto char2)
GUARD_DESCENT_STEPS = 10  # flip-free descent steps after the guard's stiffened solve
GUARD_RINGS = 6  # the flip guard's patch: vertex rings around the inverted triangles of each round
DESCENT_BARRIER = 0.1  # the descent's reweighting: rigidity 1 + mu (1/r - 1)^2 where a triangle's area ratio r < 1
NEWTON_SCHEDULE = ((1.0, 8), (0.1, 4))  # the flip-free Newton descent: (barrier weight, steps) in turn
NEWTON_BARRIER_START = 0.25  # its barrier acts on triangles whose area ratio to the rest is below this
PATH_KAPPAS = (0.3, 1, 3, 10, 30, 100, 1e3, 1e4, 1e6)  # handle_path's spring stiffnesses, in turn
PATH_STEPS = 10  # its Newton steps at each stiffness
PATH_SCHEDULE = ((1.0, 20), (0.1, 20), (0.01, 20), (0.001, 20))  # its final descent: the barrier continued
_NEWTON_WARNED = False  # newton's warning that numba cannot load (given once)
NEWTON_RINGS = 0  # its region: the guard's patch grown by this many vertex rings (None: the whole mesh); char6
# large: 0 rings 0.2743 of TPS, 3: 0.2731, 6: 0.2722, the whole mesh 0.2699 at about twice the time (0 keeps the
# guard local)


def _first_root(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Per entry, the smallest ``t > 0`` with ``a t^2 + b t + c = 0`` (``c > 0``), inf where there is none."""
    t = np.full(a.shape, np.inf)
    lin = np.abs(a) <= 1e-12 * (np.abs(b) + np.abs(c))
    m = lin & (b < 0)
    t[m] = -c[m] / b[m]
    disc = b * b - 4 * a * c
    q = ~lin & (disc >= 0)
    sq = np.sqrt(np.where(q, disc, 0.0))
    for r in ((-b - sq) / np.where(q, 2 * a, 1.0), (-b + sq) / np.where(q, 2 * a, 1.0)):
        ok = q & (r > 0)
        t[ok] = np.minimum(t[ok], r[ok])
    return t


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


@njit
def _newton_terms(x, c0, c1, c2, tri, gt, L6, mc, ms, L6_pinv, cross6, sign, rest2, mu, rhat, dof, hpos,
                  e_out, energy_out, g_out, h_out, hessian):
    """Per patch triangle ``n`` (frame ``gt[n]``, triangle ``tri[n]``, corners ``c0, c1, c2`` in the stacked
    ``x``): the energy plus barrier added to ``e_out[gt[n]]``, the energy alone (less its rest constant) to
    ``energy_out[gt[n]]``; with ``hessian``, its gradient over the corners'
    coordinates added to ``g_out`` at ``dof (N, 6)`` (-1: pinned) and a positive semidefinite approximation of
    its Hessian to ``h_out`` at ``hpos (N, 6, 6)``.

    ARAP's Hessian ``2 L - (2/n) v v^T`` (``v = (-s mc + c ms) / n``) is negative along ``v`` once ``n`` is
    small; its largest PSD part takes ``gamma = min(2/n, 2 / v^T L^+ v)`` (for cotangent weights
    ``min(2/n, 1/A)``). The barrier ``mu A b(r)`` on the area ratio ``r``, ``b = -(r - rhat)^2 log(r/rhat)``
    below ``rhat`` and 0 above (C2), contributes its Gauss-Newton part ``b'' g_r g_r^T`` (``b'' > 0``)."""
    x6 = np.empty(6)
    Lx = np.empty(6)
    Cx = np.empty(6)
    g6 = np.empty(6)
    v = np.empty(6)
    for n in range(tri.size):
        t = tri[n]
        for k in range(2):
            x6[k], x6[2 + k], x6[4 + k] = x[c0[n], k], x[c1[n], k], x[c2[n], k]
        c = 0.0
        s = 0.0
        xLx = 0.0
        xCx = 0.0
        for i in range(6):
            li = 0.0
            ci = 0.0
            for j in range(6):
                li += L6[t, i, j] * x6[j]
                ci += cross6[i, j] * x6[j]
            Lx[i], Cx[i] = li, ci
            xLx += li * x6[i]
            xCx += ci * x6[i]
            c += mc[t, i] * x6[i]
            s += ms[t, i] * x6[i]
        nrm = max(np.sqrt(c * c + s * s), 1e-300)
        e = xLx - 2.0 * nrm
        energy_out[gt[n]] += e
        k = sign[n] / rest2[t]
        r = k * xCx
        mA = 0.0
        lg = dr = ra = 0.0
        if r < rhat:
            ra = max(r, 1e-300)
            lg, dr = np.log(ra / rhat), ra - rhat
            mA = mu * 0.5 * rest2[t]
            e -= mA * dr * dr * lg
        e_out[gt[n]] += e
        if not hessian:
            continue
        b1 = mA * (-2.0 * dr * lg - dr * dr / ra) if mA > 0 else 0.0
        for i in range(6):
            g6[i] = 2.0 * Lx[i] - 2.0 * (c * mc[t, i] + s * ms[t, i]) / nrm + b1 * 2.0 * k * Cx[i]
            v[i] = (-s * mc[t, i] + c * ms[t, i]) / nrm
            if dof[n, i] >= 0:
                g_out[dof[n, i]] += g6[i]
        q = 0.0
        for i in range(6):
            for j in range(6):
                q += v[i] * L6_pinv[t, i, j] * v[j]
        gam = min(2.0 / nrm, 2.0 / max(q, 1e-300))
        b2 = mA * (-2.0 * lg - 4.0 * dr / ra + dr * dr / (ra * ra)) if mA > 0 else 0.0
        for i in range(6):
            for j in range(6):
                h = hpos[n, i, j]
                if h >= 0:
                    h_out[h] += 2.0 * L6[t, i, j] - gam * v[i] * v[j] + b2 * 4.0 * k * k * Cx[i] * Cx[j]


class FlipGuard:
    """The guard of one mesh and handle set.

    Args:
        faces: ``(T, 3)`` int64.
        rest_sign: ``(T,)`` the rest triangles' orientation (sign of the signed area).
        edge_weights: ``(3T,)`` the refinement's per-edge weights (edge ``3 t + n``: corner n -> n + 1).
        rest_ex, rest_ey: ``(3T,)`` x and y of the rest edges, same order.
        handle_vertex: ``(V,)`` bool, the vertices a handle constraint touches (always fixed).
        rest_area2: ``(T,)`` twice the rest triangles' areas (positive).
    """

    def __init__(self, faces: np.ndarray, rest_sign: np.ndarray, edge_weights: np.ndarray, rest_ex: np.ndarray,
                 rest_ey: np.ndarray, handle_vertex: np.ndarray, rest_area2: np.ndarray):
        import scipy.sparse as sp
        self.faces, self.rest_sign, self.we, self.ex, self.ey = faces, rest_sign, edge_weights, rest_ex, rest_ey
        self.rest_area2 = rest_area2
        self.handle_vertex = handle_vertex
        T, V = faces.shape[0], handle_vertex.shape[0]
        self.incidence = sp.csr_matrix((np.ones(3 * T), (np.repeat(np.arange(T), 3), faces.ravel())), shape=(T, V))
        self.adjacency = (self.incidence @ self.incidence.T).tocsr()  # triangles sharing a vertex
        # the Newton descent's per-triangle pieces over its corners' coordinates (x0, y0, x1, y1, x2, y2): edge n
        # d_n = S_n x6; the energy sum_n w_n |d_n|^2 - 2 |(c, s)| + const with (c, s) = (mc . x6, ms . x6)
        S = np.zeros((3, 2, 6))
        for n in range(3):
            S[n, :, 2 * ((n + 1) % 3):2 * ((n + 1) % 3) + 2] += np.eye(2)
            S[n, :, 2 * n:2 * n + 2] -= np.eye(2)
        w, ex, ey = (a.reshape(T, 3) for a in (edge_weights, rest_ex, rest_ey))
        self._L6 = np.einsum("tn,nij,nil->tjl", w, S, S)  # sum_n w_n S_n^T S_n
        self._mc = np.einsum("tn,nij,tni->tj", w, S, np.stack([ex, ey], -1))
        self._ms = np.einsum("tn,nij,tni->tj", w, S, np.stack([-ey, ex], -1))
        self._L6_pinv = np.linalg.pinv(self._L6, hermitian=True)
        a1, a2 = S[0], -S[2]  # corner 1 - corner 0, corner 2 - corner 0
        C = a1.T @ np.array([[0.0, 1.0], [-1.0, 0.0]]) @ a2
        self._cross6 = 0.5 * (C + C.T)  # cross(x1 - x0, x2 - x0) = x6^T C x6

    def energy(self, X: np.ndarray) -> np.ndarray:
        """``(G,)`` the refinement's (unstiffened) energy of ``X (G, V, 2)``: per triangle
        ``min_R sum_e w_e |d_e - R e_e|^2 = sum w |d|^2 + sum w |e|^2 - 2 |(c, s)|``."""
        f = self.faces
        d = X[:, f[:, [1, 2, 0]].ravel()] - X[:, f.ravel()]  # (G, 3T, 2), edge 3 t + n
        w, ex, ey = self.we, self.ex, self.ey
        c = (w * (ex * d[..., 0] + ey * d[..., 1])).reshape(X.shape[0], -1, 3).sum(-1)
        s = (w * (ex * d[..., 1] - ey * d[..., 0])).reshape(X.shape[0], -1, 3).sum(-1)
        return (w * (d * d).sum(-1)).sum(1) + float((w * (ex * ex + ey * ey)).sum()) - 2 * np.sqrt(c * c + s * s).sum(1)

    def inverted(self, X: np.ndarray) -> np.ndarray:
        """``(G, T)`` bool: inverted (or collapsed) triangles of ``X (G, V, 2)``, relative to the rest."""
        f = self.faces
        return _cross(X[:, f[:, 1]] - X[:, f[:, 0]], X[:, f[:, 2]] - X[:, f[:, 0]]) * self.rest_sign <= 0

    def guard(self, X: np.ndarray, iterations: int, rounds: int) -> np.ndarray:
        """``X (G, V, 2)``, frames with inverted triangles -> each frame's mesh with the fewest found.

        Frames still inverted after ``rounds`` rounds start again from ``X`` with the gentler stiffening
        ``RETRY_STIFFENING``, ``RETRY_ROUND_FACTOR`` times the rounds and the patch sizes ``RETRY_RINGS`` in
        turn (finer steps of the stiffness: the folds that doubling leaves, at a handle or between two limbs,
        clear; issue 12); a frame keeps the attempt with fewer inverted triangles. The flip-free descents
        (:meth:`descent`, then :meth:`newton` on the patch grown by ``NEWTON_RINGS``) then run on every cleared frame."""
        X0 = X.copy()
        best, best_n, region = self._rounds(X, iterations, rounds, FLIP_STIFFENING, GUARD_RINGS)
        for rings in RETRY_RINGS:
            left = np.nonzero(best_n > 0)[0]
            if not left.size or rounds <= 0:
                break
            again, again_n, again_region = self._rounds(X0[left], iterations, RETRY_ROUND_FACTOR * rounds,
                                                        RETRY_STIFFENING, rings)
            ok = again_n < best_n[left]
            best[left[ok]], best_n[left[ok]], region[left[ok]] = again[ok], again_n[ok], again_region[ok]
        done = np.nonzero((best_n == 0) & region.any(1))[0]
        if done.size:
            best[done] = self.descent(best[done], region[done], GUARD_DESCENT_STEPS)
            best[done] = self.newton(best[done], self._grown(region[done], NEWTON_RINGS))
        return best

    def _grown(self, region: np.ndarray, rings) -> np.ndarray:
        """``region (G, T)`` grown by ``rings`` vertex rings (None: every triangle)."""
        if rings is None:
            return np.ones_like(region)
        grow = region.T.astype(np.float64)
        for _ in range(rings):
            grow = self.adjacency @ grow
        return grow.T > 0

    def _rounds(self, X: np.ndarray, iterations: int, rounds: int, stiffening: float, rings: int):
        """The stiffening rounds on ``X (G, V, 2)`` (changed): each frame's mesh with the fewest inverted
        triangles found, their number ``(G,)``, and the patches ``(G, T)``."""
        G, T, V = X.shape[0], self.faces.shape[0], X.shape[1]
        stiff = np.ones((G, T))
        region = np.zeros((G, T), dtype=bool)
        inv = self.inverted(X)
        best, best_n = X.copy(), inv.sum(1)
        a = np.arange(G)  # the frames still inverted
        for _ in range(rounds):
            keep = inv.any(1)
            a, bad = a[keep], inv[keep]
            if not a.size:
                break
            near = (self.adjacency @ bad.T.astype(np.float64)).T > 0
            stiff[a] = np.where(near, stiff[a] * stiffening, stiff[a])
            grow = bad.T.astype(np.float64)
            for _ in range(rings):
                grow = self.adjacency @ grow
            region[a] |= grow.T > 0
            p = _Patches(self, region[a])
            x = X[a].reshape(-1, 2)
            if p.n:
                w = p.weights(stiff[a][p.gt, p.tri])
                X[a] = p.iterate(x, w, p.factor(w).solve, iterations, until_unfolded=True).reshape(-1, V, 2)
            # every inverted triangle lies in its frame's region, and nothing outside it moves
            inv = np.zeros((a.size, T), dtype=bool)
            inv[p.gt, p.tri] = p.inverted(x)
            n = inv.sum(1)
            better = a[n < best_n[a]]
            best[better], best_n[better] = X[better], n[n < best_n[a]]
        return best, best_n, region

    def descent(self, X: np.ndarray, region: np.ndarray, steps: int, barrier: float = DESCENT_BARRIER) -> np.ndarray:
        """Flip-free descent of the unstiffened energy on each frame's patch ``region (G, T)`` from a flip-free
        ``X (G, V, 2)``. Each step solves one local/global iteration with the rigidity of every patch triangle
        times ``1 + barrier (1/r - 1)^2`` where its area ratio to the rest ``r`` is below 1 (a reweighting in
        the spirit of a barrier on the areas: the plain iterate of a clip that the guard had to unfold wants
        the fold back, so an unweighted step is cut to nothing at once), then goes to ``x + t (y - x)``, ``y``
        that iterate and ``t = min(1, 0.8 t_max)``, ``t_max`` the first time a triangle's area reaches zero on
        the segment (a quadratic per triangle, as SLIM's line search bounds its steps). A frame keeps the
        step only where its unweighted energy falls, else its next step is halved; a frame whose step is cut
        below 1e-6 stops. So the energy never rises and no triangle inverts. With ``barrier=0`` and nothing
        folding this is the plain local/global iteration.
        """
        G, V = X.shape[:2]
        p = _Patches(self, region)
        x = X.reshape(G * V, 2).copy()
        if not p.n:
            return x.reshape(G, V, 2)
        c0, c1, c2 = p.corners
        fi, ff = p.free_idx, p.free_frame
        moving, scale, e_x = np.ones(G, dtype=bool), np.ones(G), p.energy(x)
        for _ in range(steps):
            a1, a2 = x[c1] - x[c0], x[c2] - x[c0]
            stiff = np.ones(p.gt.size)
            if barrier > 0:
                r = p.sign * _cross(a1, a2) / p.rest2
                stiff = 1.0 + barrier * np.maximum(0.0, 1.0 / np.maximum(r, 1e-12) - 1.0) ** 2
            w = p.weights(stiff)
            D = np.zeros_like(x)
            D[fi] = p.banded_factor(w).solve(p.rhs(x, w)) - x[fi]
            b1, b2 = D[c1] - D[c0], D[c2] - D[c0]
            tr = _first_root(p.sign * _cross(b1, b2), p.sign * (_cross(a1, b2) + _cross(b1, a2)), p.sign * _cross(a1, a2))
            t_max = np.full(G, np.inf)
            np.minimum.at(t_max, p.gt, tr)
            tau = np.minimum(1.0, 0.8 * t_max) * scale
            moving &= tau > 1e-6
            if not moving.any():
                break
            xn = x.copy()
            xn[fi] += np.where(moving, tau, 0.0)[ff, None] * D[fi]
            e_n = p.energy(xn)
            ok = moving & (e_n < e_x)
            take = fi[ok[ff]]
            x[take], e_x[ok] = xn[take], e_n[ok]
            scale[moving & ~ok] *= 0.5
        return x.reshape(G, V, 2)


    def newton(self, X: np.ndarray, region: np.ndarray, schedule=None,
               rhat: float = NEWTON_BARRIER_START, springs=None) -> np.ndarray:
        """Flip-free Newton descent of the unstiffened energy on each frame's ``region (G, T)`` from a flip-free
        ``X (G, V, 2)``: for each ``(mu, steps)`` of ``schedule`` (default ``NEWTON_SCHEDULE``), projected
        Newton steps on the energy plus a barrier ``mu A b(r)`` on the area ratios below ``rhat`` (zero above, so the barrier leaves unsquashed
        triangles to the energy alone), each cut before any triangle's area reaches zero (the first root of
        a quadratic per triangle, Smith and Schaefer's inversion-free line search) and backtracked until the
        energy plus barrier falls (Armijo). The Hessian's pattern is the same at every step: its symbolic
        Cholesky is found once (transfer's ``SPDFactor``), each step refactors numerically. Each frame keeps
        the iterate of lowest unstiffened energy it met, so the energy never rises and no triangle inverts.
        Where numba cannot load, ``X`` is returned as it is.

        ``springs = (vertices, targets, kappa)`` (stacked vertex ids ``g V + v``, ``(n, 2)``, a float): the
        handles are not pinned but pulled to ``targets`` by ``kappa |x - target|^2`` added to the objective
        (for :meth:`handle_path`; they must be free: every triangle round them in ``region``); the last iterate
        is returned (its handles are not at their targets, so a lowest-energy iterate means nothing).
        """
        from ..transfer._sparse import SPDFactor
        import scipy.sparse as sp
        G, V = X.shape[:2]
        schedule = NEWTON_SCHEDULE if schedule is None else schedule
        p = _Patches(self, region, pin_handles=springs is None)
        x = X.reshape(G * V, 2).copy()
        if springs is not None:  # (checked before any early return: bad springs are refused either way)
            free = np.zeros(G * V, dtype=bool)
            free[p.free_idx] = True
            pinned = np.asarray(springs[0])[~free[springs[0]]]
            if pinned.size:
                raise InputError(f"springs: expected vertices that the region leaves free, got {pinned.size} "
                                 f"pinned by triangles outside it (stacked ids g V + v: {pinned[:5].tolist()})")
        if not p.n or not schedule:
            return x.reshape(G, V, 2)
        if not available():  # (its kernel run as Python loops would take minutes)
            global _NEWTON_WARNED
            if not _NEWTON_WARNED:  # the results differ from numba's: say so, once per process
                _NEWTON_WARNED = True
                warn("flip guard: numba cannot load, so its Newton descent is skipped; guarded frames keep the "
                     "reweighted descent's mesh (more distortion than where numba loads)")
            return x.reshape(G, V, 2)
        loc = np.full(G * V, -1)
        loc[p.free_idx] = np.arange(p.n)
        c0, c1, c2 = p.corners
        # the Hessian's pattern: 2 x 2 blocks on the free vertices' graph, CSR rows (a, x), (a, y) each listing
        # the neighbours b of a in order as (b, x), (b, y); built on the vertex pairs, then expanded
        n = p.n
        lv = np.stack([loc[c0], loc[c1], loc[c2]], 1)  # (N, 3) the corners' free index, -1 pinned
        both = (lv[:, :, None] >= 0) & (lv[:, None, :] >= 0)
        va = np.broadcast_to(lv[:, :, None], both.shape)[both]
        vb = np.broadcast_to(lv[:, None, :], both.shape)[both]
        vkeys, vpos = np.unique(np.concatenate([va * n + vb, np.arange(n) * (n + 1)]), return_inverse=True)
        row, col = vkeys // n, vkeys % n
        vptr = np.searchsorted(row, np.arange(n + 1))
        deg = np.diff(vptr)
        rank = np.arange(vkeys.size) - vptr[row]

        def at(k, px, qx):  # the CSR position of coordinate px of vertex entry k's row, coordinate qx of its column
            return 4 * vptr[row[k]] + px * 2 * deg[row[k]] + 2 * rank[k] + qx
        nd = 2 * n
        indptr = np.concatenate([(4 * vptr[:-1, None] + np.arange(2) * 2 * deg[:, None]).ravel(), [4 * vkeys.size]])
        indices = np.empty(4 * vkeys.size, dtype=np.int64)
        for px in range(2):
            for qx in range(2):
                indices[at(np.arange(vkeys.size), px, qx)] = 2 * col + qx
        kpair = np.full(both.shape, -1, dtype=np.int64)
        kpair[both] = vpos[:va.size]
        kd = vpos[va.size:]  # each free vertex's diagonal entry
        pos_d = np.concatenate([at(kd, 0, 0), at(kd, 1, 1)])
        dof = np.where(np.repeat(lv, 2, axis=1) >= 0, 2 * np.repeat(lv, 2, axis=1) + np.tile([0, 1], 3), -1)
        hpos = np.full((lv.shape[0], 6, 6), -1, dtype=np.int64)
        kk = np.maximum(kpair, 0)
        for px in range(2):
            for qx in range(2):
                hpos[:, px::2, qx::2] = np.where(kpair >= 0, at(kk, px, qx), -1)
        nnz = 4 * vkeys.size
        fr = p.free_frame
        # each frame's Hessian entries are contiguous (rows by free vertex, free vertices by frame)
        frames_present, first_vertex = np.unique(fr, return_index=True)
        entry_start = indptr[2 * first_vertex]
        diag_frame = np.searchsorted(frames_present, np.concatenate([fr, fr]))  # pos_d's frames
        best = x.copy()
        analysis = e_best = None
        consts = (c0, c1, c2, p.tri, p.gt, self._L6, self._mc, self._ms, self._L6_pinv, self._cross6, p.sign,
                  self.rest_area2)

        def keep(x, e_x, e_best):  # each frame's iterate of lowest (unstiffened, unbarriered) energy so far
            if e_best is None:
                return e_x.copy()
            low = e_x < e_best
            sel = p.free_idx[low[fr]]
            best[sel], e_best[low] = x[sel], e_x[low]
            return e_best

        def terms(x, mu, hessian):  # energy plus barrier, the energy alone, gradient, Hessian values
            obj, e, gv, data = np.zeros(G), p.rest_edge.copy(), np.zeros(nd), np.zeros(nnz if hessian else 0)
            _newton_terms(x, *consts, mu, rhat, dof, hpos, obj, e, gv, data, hessian)
            if springs is not None:
                sv, target, kappa = springs
                r = x[sv] - target
                obj += np.bincount(sv // V, weights=kappa * (r * r).sum(1), minlength=G)
                if hessian:
                    li = loc[sv]  # (np.add.at: a vertex named twice is counted twice, as in obj)
                    np.add.at(gv, 2 * li, 2 * kappa * r[:, 0])
                    np.add.at(gv, 2 * li + 1, 2 * kappa * r[:, 1])
                    np.add.at(data, pos_d[li], 2 * kappa)
                    np.add.at(data, pos_d[n + li], 2 * kappa)
            return obj, e, gv, data

        for mu, steps in schedule:
            for _ in range(steps):
                obj, e_x, gv, data = terms(x, mu, True)
                e_best = keep(x, e_x, e_best)
                # the vertices of degenerate triangles; scaled per frame, so that frames do not interact (a
                # barrier term of one frame near its pole set the damping of all: char6 large's whole-mesh
                # handle paths failed on 24 of 44 frames batched, on none of them alone)
                fmax = np.maximum.reduceat(np.abs(data), entry_start)
                data[pos_d] += 1e-10 * fmax[diag_frame]
                f = SPDFactor(sp.csr_matrix((data, indices, indptr), shape=(nd, nd)), "flip guard's Newton step",
                              analysis=analysis)
                analysis = analysis or f.analysis()
                dv = -f.solve(gv).reshape(-1, 2)
                D = np.zeros_like(x)
                D[p.free_idx] = dv
                a1, a2, b1, b2 = x[c1] - x[c0], x[c2] - x[c0], D[c1] - D[c0], D[c2] - D[c0]
                tr = _first_root(p.sign * _cross(b1, b2), p.sign * (_cross(a1, b2) + _cross(b1, a2)),
                                 p.sign * _cross(a1, a2))
                t = np.full(G, np.inf)
                np.minimum.at(t, p.gt, tr)
                t = np.minimum(1.0, 0.9 * t)
                slope = np.bincount(fr, weights=(gv.reshape(-1, 2) * dv).sum(1), minlength=G)  # < 0
                take = np.zeros(G, dtype=bool)
                for _ in range(20):  # backtracking, per frame
                    xn = x.copy()
                    xn[p.free_idx] += np.where(take, 0.0, t)[fr, None] * dv
                    take |= terms(xn, mu, False)[0] <= obj + 1e-4 * t * slope
                    if take.all():
                        break
                    t = np.where(take, t, 0.5 * t)
                t = np.where(take, t, 0.0)
                x[p.free_idx] += t[fr, None] * dv
        if springs is not None:
            return x.reshape(G, V, 2)
        keep(x, terms(x, 0.0, False)[1], e_best)
        return best.reshape(G, V, 2)

    def handle_path(self, X: np.ndarray, targets: np.ndarray, handles: np.ndarray, kappas=PATH_KAPPAS,
                    steps: int = PATH_STEPS, schedule=PATH_SCHEDULE, tol: float = 1e-2):
        """A flip-free path of the handles from where ``X (G, V, 2)`` (flip-free) has them to ``targets
        (G, K, 2)`` (``handles (K,)`` their vertices), then the Newton descent with its barrier continued.

        Every vertex moves, the handles pulled by springs of growing stiffness ``kappas`` (``steps`` Newton
        steps on energy plus barrier (weight 1) plus springs at each): every step is cut before a triangle
        inverts, so the mesh stays flip-free all along; then the handles are set on their targets (they are
        within ``tol`` px by then, or the frame failed) and :meth:`newton` with ``schedule`` on the whole mesh
        descends from there. A search for other flip-free basins than the guard's (issue 12): from the rest
        mesh, or from a neighbouring frame's flip-free mesh (a temporal continuation).

        Returns:
            ``(G, V, 2)`` meshes and ``(G,)`` bool: the frame reached its handles flip-free (else its mesh
            is ``X``'s).
        """
        G, V = X.shape[:2]
        T = self.faces.shape[0]
        handles = np.asarray(handles)
        mine = np.flatnonzero(self.handle_vertex)
        # the springs free every handle vertex and the final descent pins them all: another set would leave
        # some handles unpulled or pinned off their targets while ``ok`` said they were reached
        if (handles.ndim != 1 or not np.issubdtype(handles.dtype, np.integer) or handles.size != mine.size
                or not np.array_equal(np.sort(handles), mine)):
            raise InputError(f"handles: expected the guard's {mine.size} handle vertices, each once (in any "
                             f"order), got {handles.tolist()[:8]}{' ...' if handles.size > 8 else ''}")
        targets = np.asarray(targets, dtype=np.float64)
        if targets.shape != (G, handles.size, 2):
            raise InputError(f"targets: expected shape ({G}, {handles.size}, 2) (frames, handles, xy), got "
                             f"{targets.shape}")
        region = np.ones((G, T), dtype=bool)
        sv = (np.arange(G)[:, None] * V + handles[None]).ravel()
        tg = targets.reshape(-1, 2)
        x = X.copy()
        for kappa in kappas:
            x = self.newton(x, region, ((1.0, steps),), springs=(sv, tg, float(kappa)))
        flat = x.reshape(-1, 2)
        close = np.abs(flat[sv] - tg).reshape(G, -1).max(1) <= tol
        flat[sv] = tg
        ok = close & ~self.inverted(x).any(1)
        out = X.copy()
        if ok.any():
            out[ok] = self.newton(x[ok], region[ok], schedule)
        return out, ok

    def relaxation_bound(self, X: np.ndarray, iterations: int = 3000, tol: float = 1e-10) -> np.ndarray:
        """``(G,)`` a lower bound on the energy of every mesh, folded or not, with the handles where ``X (G, V,
        2)`` has them: the energy with each triangle's rotation relaxed to the disk of scaled rotations
        ``|(c, s)| <= 1`` (conv SO(2)), ``sum_t A_t dist(J_t, disk)^2`` (the cotangent weights' identity
        holds for any matrix), minimised by alternating local steps (``(c, s)`` scaled into the disk) and
        global solves. That energy is jointly convex in the mesh and the relaxed rotations, so the iteration
        goes down to its global minimum (stopped when a sweep lowers no frame by more than ``tol`` relative).
        The value is that minimum to the stopping tolerance, not certified (the iteration comes down to it from
        above; a warning says where ``iterations`` ran out first). With
        the refinement's area weights (``energy: area``) it bounds the measured distortion. Compression costs
        nothing in it, so it is loose where a mesh must squash; restricting to flip-free Jacobians leaves the
        per-triangle convex envelope unchanged wherever the anticonformal part is below 1, so no such
        relaxation tells folded from flip-free meshes (docs/retarget2d.md, char6)."""
        if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)) or iterations < 1:
            raise InputError(f"iterations: expected an integer >= 1, got {iterations!r}")
        G, V = X.shape[:2]
        p = _Patches(self, np.ones((G, self.faces.shape[0]), dtype=bool))
        x = X.reshape(-1, 2).copy()
        w = p.we
        k = (w * (p.ex ** 2 + p.ey ** 2)).reshape(-1, 3).sum(1)  # sum w |e|^2: (c, s) / k is the best scaled rotation
        wex, wey = (w * p.ex).reshape(-1, 3), (w * p.ey).reshape(-1, 3)

        def relaxed(x):
            d = (x[p.ej] - x[p.ei]).reshape(-1, 3, 2)
            c = (wex * d[..., 0] + wey * d[..., 1]).sum(1)
            s = (wex * d[..., 1] - wey * d[..., 0]).sum(1)
            nrm = np.sqrt(c * c + s * s)
            rho = np.minimum(nrm / k, 1.0)
            per = (w.reshape(-1, 3) * (d * d).sum(-1)).sum(1) - 2 * rho * nrm + rho * rho * k
            return np.bincount(p.gt, weights=per, minlength=G), d, c, s, nrm

        if not p.n:  # every vertex a handle: nothing to minimise (and no system to factor)
            return relaxed(x)[0]
        solve = p.factor(w).solve
        b_pin = p._weighted(x, w)[2]  # the handles do not move
        e, converged = None, False
        for _ in range(iterations):
            e_new, d, c, s, nrm = relaxed(x)
            if e is not None and (e - e_new <= tol * np.abs(e_new)).all():
                e, converged = e_new, True
                break
            e = e_new
            sc = 1.0 / np.maximum(nrm, k)
            cos, sin = (c * sc)[:, None], (s * sc)[:, None]
            r = np.empty((wex.size, 2))
            r[:, 0] = (cos * wex - sin * wey).ravel()
            r[:, 1] = (sin * wex + cos * wey).ravel()
            x[p.free_idx] = solve(p.DT @ r - b_pin)
        if not converged:  # the value comes down to the minimum from above: unconverged, it may not bound
            warn(f"flip guard: relaxation_bound stopped at its {iterations} iterations before the relative "
                 f"tolerance {tol:g}: the value may lie above the relaxed minimum, so it may not be a lower bound")
        return np.minimum(e, relaxed(x)[0])


class _Patches:
    """The patches ``region (G, T)`` of G frames as one block-diagonal system: the vertices of each frame's
    region move, except handles and vertices that also belong to a triangle outside it (so the energy outside
    is unchanged). Everything but the weights is built once here: the reweighted descent only reassembles and
    refactors (:meth:`factor`), and every local step, energy and fold test runs on the patches' edges alone.
    """

    def __init__(self, guard: "FlipGuard", region: np.ndarray, pin_handles: bool = True):
        import scipy.sparse as sp
        G, V = region.shape[0], guard.handle_vertex.shape[0]
        f = guard.faces
        inside = (guard.incidence.T @ region.T.astype(np.float64)).T > 0  # (G, V) vertices of the patch
        pinned = (guard.incidence.T @ (~region).T.astype(np.float64)).T > 0
        if pin_handles:
            pinned |= guard.handle_vertex[None]
        free = (inside & ~pinned).ravel()  # over the G x V stacked vertices
        self.G, self.V = G, V
        self.gt, self.tri = np.nonzero(region)  # the patches' triangles: frame, triangle
        self.n = n = int(free.sum())
        self.free_idx = np.nonzero(free)[0]
        self.free_frame = self.free_idx // V
        loc = np.full(G * V, -1)
        loc[free] = np.arange(n)
        e = (3 * self.tri[:, None] + np.arange(3)).ravel()  # edge rows (edge n: corner n -> n + 1)
        off = np.repeat(self.gt * V, 3)
        self.ei, self.ej = f[self.tri].ravel() + off, f[self.tri][:, [1, 2, 0]].ravel() + off  # stacked vertex ids
        self.corners = (self.ei[0::3], self.ei[1::3], self.ei[2::3])  # the patch triangles' corners, stacked ids
        self.we, self.ex, self.ey = guard.we[e], guard.ex[e], guard.ey[e]
        self.rest_edge = np.bincount(self.gt, weights=(self.we * (self.ex ** 2 + self.ey ** 2)).reshape(-1, 3).sum(1),
                                     minlength=G)
        self.sign, self.rest2 = guard.rest_sign[self.tri], guard.rest_area2[self.tri]
        self.ei_fixed, self.ej_fixed = (loc[self.ei] < 0)[:, None], (loc[self.ej] < 0)[:, None]
        self.pinned_edges = np.nonzero(self.ei_fixed[:, 0] | self.ej_fixed[:, 0])[0]
        self._band = None
        if not n:
            return
        li, lj = loc[self.ei], loc[self.ej]
        rows = np.arange(e.size)
        fi, fj = li >= 0, lj >= 0
        # D^T for the free ends (edge row: +1 at its end j, -1 at its start i)
        self.DT = sp.csr_matrix((np.concatenate([np.ones(fj.sum()), -np.ones(fi.sum())]),
                                 (np.concatenate([lj[fj], li[fi]]), np.concatenate([rows[fj], rows[fi]]))),
                                shape=(n, e.size))
        self.DT_pin = self.DT[:, self.pinned_edges]  # its pinned edges' columns, used by every local step

    def weights(self, stiff: np.ndarray) -> np.ndarray:
        """The per-edge weights for rigidities times ``stiff``, one entry per patch triangle (``(gt, tri)`` order)."""
        return self.we * np.repeat(stiff, 3)

    def matrix(self, w: np.ndarray):
        """The patches' system ``D^T W D`` (CSC) for the edge weights ``w``."""
        return (self.DT.multiply(w[None]) @ self.DT.T).tocsc()

    def factor(self, w: np.ndarray):
        """The factor of the system for ``w`` (``splu``: on these patches, each round a new pattern, it
        factors and solves faster than transfer's ``SPDFactor``, whose ordering and analysis a fresh pattern
        pays each time; measured in issue 12's sixth round)."""
        import scipy.sparse.linalg as spla
        return spla.splu(self.matrix(w))

    def banded_factor(self, w: np.ndarray):
        """The factor of the system for ``w`` as a banded Cholesky in a reverse Cuthill-McKee order (the order
        and the band's layout found once per patches): for the descent, which refactors every step and solves
        once, 2-3x faster to factor than ``splu`` on these patches (slower to solve). ``splu`` where the
        system is not positive definite (negative cotangent weights)."""
        from scipy.linalg import lapack
        if self._band is None:
            from scipy.sparse.csgraph import reverse_cuthill_mckee
            import scipy.sparse as sp
            perm = reverse_cuthill_mckee(sp.csr_matrix(self.matrix(np.ones_like(w))), symmetric_mode=True)
            iperm = np.argsort(perm)
            coo = self.DT.tocoo()  # entry (vertex, edge, +-1); K[a, b] = sum over edges of s_a s_b w_e
            by_edge = np.argsort(coo.col, kind="stable")
            v, e, sgn = iperm[coo.row[by_edge]], coo.col[by_edge], coo.data[by_edge]
            first = np.r_[True, e[1:] != e[:-1]]
            pair = ~first  # an edge with both ends free: its two entries are consecutive
            ends = np.concatenate([v, v[1:][pair[1:]]]), np.concatenate([v, v[:-1][pair[1:]]])
            src = np.concatenate([e, e[1:][pair[1:]]])
            sg = np.concatenate([sgn * sgn, (sgn[1:] * sgn[:-1])[pair[1:]]])
            lo, hi = np.minimum(*ends), np.maximum(*ends)
            bw = int((hi - lo).max())
            self._band = (perm, iperm, bw, (hi - lo) * self.n + lo, src, sg)
        perm, iperm, bw, flat, src, sg = self._band
        ab = np.bincount(flat, weights=sg * w[src], minlength=(bw + 1) * self.n).reshape(bw + 1, self.n)
        c, info = lapack.dpbtrf(ab, lower=1)
        if info != 0:
            return self.factor(w)

        class _Solve:
            @staticmethod
            def solve(b):
                x, _ = lapack.dpbtrs(c, b[perm], lower=1)
                return x[iperm]
        return _Solve

    def inverted(self, x: np.ndarray) -> np.ndarray:
        """Per patch triangle (``(gt, tri)`` order): inverted or collapsed in ``x (G V, 2)`` (stacked)."""
        c0, c1, c2 = self.corners
        return _cross(x[c1] - x[c0], x[c2] - x[c0]) * self.sign <= 0

    def energy(self, x: np.ndarray) -> np.ndarray:
        """``(G,)`` the unstiffened energy of each frame's patch triangles (``x (G V, 2)`` stacked)."""
        d = x[self.ej] - x[self.ei]
        w = self.we
        c = (w * (self.ex * d[:, 0] + self.ey * d[:, 1])).reshape(-1, 3).sum(1)
        s = (w * (self.ex * d[:, 1] - self.ey * d[:, 0])).reshape(-1, 3).sum(1)
        per = (w * (d * d).sum(1)).reshape(-1, 3).sum(1) - 2 * np.sqrt(c * c + s * s)
        return np.bincount(self.gt, weights=per, minlength=self.G) + self.rest_edge

    def iterate(self, x: np.ndarray, w: np.ndarray, solve, iterations: int, until_unfolded: bool = False) -> np.ndarray:
        """Local/global iterations of the energy with edge weights ``w`` on the patches, from ``x (G V, 2)``
        (stacked; changed in place and returned); ``solve(rhs (n, 2))`` solves the patches' system for these
        weights. ``until_unfolded``: a frame stops moving once its patch holds no inverted triangle."""
        if not self.n:
            return x
        wex, wey, b_pin = self._weighted(x, w)
        moving = np.ones(self.G, dtype=bool)
        for it in range(iterations):
            d = (x[self.ej] - x[self.ei]).reshape(-1, 3, 2)
            if until_unfolded and it:  # corner 1 - corner 0 = edge 0, corner 2 - corner 0 = -edge 2
                moving &= np.bincount(self.gt, weights=(_cross(d[:, 2], d[:, 0]) * self.sign <= 0), minlength=self.G) > 0
                if not moving.any():
                    break
            sol = solve(self._local(d, wex, wey, b_pin))
            if until_unfolded and not moving.all():
                m = moving[self.free_frame]
                x[self.free_idx[m]] = sol[m]
            else:
                x[self.free_idx] = sol
        return x

    def rhs(self, x: np.ndarray, w: np.ndarray) -> np.ndarray:
        """``(n, 2)`` the global step's right-hand side after one local step from ``x (G V, 2)``, weights ``w``."""
        return self._local((x[self.ej] - x[self.ei]).reshape(-1, 3, 2), *self._weighted(x, w))

    def _weighted(self, x: np.ndarray, w: np.ndarray):
        """The weighted rest edges, and the pinned vertices' part of the right-hand side, ``D^T W d_pinned``."""
        k = self.pinned_edges
        wd = w[k, None] * (x[self.ej[k]] * self.ej_fixed[k] - x[self.ei[k]] * self.ei_fixed[k])
        return (w * self.ex).reshape(-1, 3), (w * self.ey).reshape(-1, 3), self.DT_pin @ wd

    def _local(self, d: np.ndarray, wex: np.ndarray, wey: np.ndarray, b_pin: np.ndarray) -> np.ndarray:
        """The local step (each triangle's best rotation for its edges ``d (T_p, 3, 2)``, 2 x 2 polar
        decomposition in closed form) and the global step's right-hand side ``D^T W (R e - d_pinned)``."""
        c = (wex * d[..., 0] + wey * d[..., 1]).sum(1)
        s = (wex * d[..., 1] - wey * d[..., 0]).sum(1)
        nrm = np.sqrt(c * c + s * s)
        zero = nrm == 0
        nrm[zero] = 1.0
        cos, sin = (c / nrm)[:, None], (s / nrm)[:, None]
        cos[zero] = 1.0  # a collapsed triangle: the identity
        r = np.empty((wex.size, 2))
        r[:, 0] = (cos * wex - sin * wey).ravel()
        r[:, 1] = (sin * wex + cos * wey).ravel()
        return self.DT @ r - b_pin
