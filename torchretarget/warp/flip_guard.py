"""The ARAP refinement's flip guard, for all guarded frames of a clip at once.

On a frame that still holds inverted triangles after the refinement, each round multiplies the rigidity of
the inverted triangles and of those sharing a vertex with them by ``FLIP_STIFFENING`` (an inverted triangle
then costs more than a squashed one, so the stiffened region shrinks instead of folding) and iterates the
refinement's energy on a patch around them (``GUARD_RINGS`` vertex rings, the patches of earlier rounds
kept), the handles and every vertex that also belongs to a triangle outside the patch fixed where they are,
until the patch holds no inverted triangle. From a flip-free result a flip-free descent lowers the
unstiffened energy again (reweighted local/global steps cut before any triangle inverts, kept where the
energy falls).

Every frame has its own patch and stiffening, but the frames do not interact: the patches of all frames of
a round form one block-diagonal system, assembled and factored once per round (and once for the descent),
and every local step runs on all of them at once. Per frame this is the same computation as guarding the
frames one by one (the per-frame assembly, factorisation and Python loop it replaced cost 96 % of a folding
clip's time).
"""
from __future__ import annotations

import numpy as np

FLIP_STIFFENING = 2.0  # factor applied per round to the rigidity of inverted triangles and their neighbours
GUARD_DESCENT_STEPS = 10  # flip-free descent steps after the guard's stiffened solve
GUARD_RINGS = 6  # the flip guard's patch: vertex rings around the inverted triangles of each round
DESCENT_BARRIER = 0.1  # the descent's reweighting: rigidity 1 + mu (1/r - 1)^2 where a triangle's area ratio r < 1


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
        """``X (G, V, 2)``, frames with inverted triangles -> each frame's mesh with the fewest found."""
        G, T = X.shape[0], self.faces.shape[0]
        stiff = np.ones((G, T))
        region = np.zeros((G, T), dtype=bool)
        best, best_n = X.copy(), self.inverted(X).sum(1)
        a = np.arange(G)  # the frames still inverted
        for _ in range(rounds):
            bad = self.inverted(X[a])
            a, bad = a[bad.any(1)], bad[bad.any(1)]
            if not a.size:
                break
            near = (self.adjacency @ bad.T.astype(np.float64)).T > 0
            stiff[a] = np.where(near, stiff[a] * FLIP_STIFFENING, stiff[a])
            grow = bad.T.astype(np.float64)
            for _ in range(GUARD_RINGS):
                grow = self.adjacency @ grow
            region[a] |= grow.T > 0
            X[a] = self._patch_solver(region[a], stiff[a])(X[a], iterations, until_unfolded=True)
            n = self.inverted(X[a]).sum(1)
            better = a[n < best_n[a]]
            best[better], best_n[better] = X[better], n[n < best_n[a]]
        done = np.nonzero((best_n == 0) & region.any(1))[0]
        if done.size:
            best[done] = self.descent(best[done], region[done], GUARD_DESCENT_STEPS)
        return best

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
        G = X.shape[0]
        g, t = np.nonzero(region)
        f, sign, rest2 = self.faces[t], self.rest_sign[t], self.rest_area2[t]
        moving, scale, e_x = np.ones(G, dtype=bool), np.ones(G), self.energy(X)
        X = X.copy()
        for _ in range(steps):
            a1, a2 = X[g, f[:, 1]] - X[g, f[:, 0]], X[g, f[:, 2]] - X[g, f[:, 0]]
            stiff = np.ones(region.shape)
            if barrier > 0:
                r = sign * _cross(a1, a2) / rest2
                stiff[g, t] = 1.0 + barrier * np.maximum(0.0, 1.0 / np.maximum(r, 1e-12) - 1.0) ** 2
            D = self._patch_solver(region, stiff)(X, 1) - X
            b1, b2 = D[g, f[:, 1]] - D[g, f[:, 0]], D[g, f[:, 2]] - D[g, f[:, 0]]
            tr = _first_root(sign * _cross(b1, b2), sign * (_cross(a1, b2) + _cross(b1, a2)), sign * _cross(a1, a2))
            t_max = np.full(G, np.inf)
            np.minimum.at(t_max, g, tr)
            tau = np.minimum(1.0, 0.8 * t_max) * scale
            moving &= tau > 1e-6
            if not moving.any():
                break
            Xn = X + np.where(moving, tau, 0.0)[:, None, None] * D
            e_n = self.energy(Xn)
            ok = moving & (e_n < e_x)
            X[ok], e_x[ok] = Xn[ok], e_n[ok]
            scale[moving & ~ok] *= 0.5
        return X

    def _patch_solver(self, region: np.ndarray, stiff: np.ndarray):
        """Local/global iterations of the refinement's energy, rigidities times ``stiff (G, T)``, on each frame's
        triangles ``region (G, T)``: their vertices move, except handles and vertices that also belong to a
        triangle outside the region (so the energy outside is unchanged). Returns
        ``step(X (G, V, 2), iterations, until_unfolded) -> (G, V, 2)``; the patches' block-diagonal system is
        factored once here. ``until_unfolded``: a frame stops moving once its patch holds no inverted triangle.
        """
        import scipy.sparse as sp
        import scipy.sparse.linalg as spla
        G, V = region.shape[0], self.handle_vertex.shape[0]
        f = self.faces
        inside = (self.incidence.T @ region.T.astype(np.float64)).T > 0  # (G, V) vertices of the patch
        pinned = ((self.incidence.T @ (~region).T.astype(np.float64)).T > 0) | self.handle_vertex[None]
        free = (inside & ~pinned).ravel()  # over the G x V stacked vertices
        gt, tri = np.nonzero(region)  # the patches' triangles: frame, triangle
        if not free.any():
            return lambda X, iterations, until_unfolded=False: X
        loc = np.full(G * V, -1)
        loc[free] = np.arange(int(free.sum()))
        e = (3 * tri[:, None] + np.arange(3)).ravel()  # edge rows (edge n: corner n -> n + 1)
        off = np.repeat(gt * V, 3)
        ei, ej = f[tri][:, [0, 1, 2]].ravel() + off, f[tri][:, [1, 2, 0]].ravel() + off  # stacked vertex ids
        w = self.we[e] * np.repeat(stiff[gt, tri], 3)
        ex, ey = self.ex[e], self.ey[e]
        rows = np.arange(e.size)
        fi, fj = loc[ei] >= 0, loc[ej] >= 0
        Df = sp.csr_matrix((np.concatenate([np.ones(fj.sum()), -np.ones(fi.sum())]),
                            (np.concatenate([rows[fj], rows[fi]]), np.concatenate([loc[ej[fj]], loc[ei[fi]]]))),
                           shape=(e.size, loc.max() + 1))
        DtW = (Df.T @ sp.diags(w)).tocsr()
        lu = spla.splu((DtW @ Df).tocsc())
        free_idx = np.nonzero(free)[0]
        free_frame = free_idx // V
        ft = np.stack([ei[0::3], ei[1::3], ei[2::3]], 1)  # the patch triangles' corners, stacked ids
        sign = self.rest_sign[tri]

        def step(X: np.ndarray, iterations: int, until_unfolded: bool = False) -> np.ndarray:
            x = X.reshape(G * V, 2).copy()
            fixed = x.copy()
            fixed[free] = 0.0
            d_fixed = fixed[ej] - fixed[ei]  # the pinned vertices' part of every edge
            moving = np.ones(G, dtype=bool)
            for _ in range(iterations):
                d = x[ej] - x[ei]
                c = (w * (ex * d[:, 0] + ey * d[:, 1])).reshape(-1, 3).sum(1)
                s = (w * (ex * d[:, 1] - ey * d[:, 0])).reshape(-1, 3).sum(1)
                n = np.sqrt(c * c + s * s)
                ok = n > 0
                cos = np.repeat(np.where(ok, c / np.where(ok, n, 1.0), 1.0), 3)
                sin = np.repeat(np.where(ok, s / np.where(ok, n, 1.0), 0.0), 3)
                target = np.stack([cos * ex - sin * ey, sin * ex + cos * ey], 1)
                sol = lu.solve(np.ascontiguousarray(DtW @ (target - d_fixed)))
                if until_unfolded and not moving.all():
                    m = moving[free_frame]
                    x[free_idx[m]] = sol[m]
                else:
                    x[free_idx] = sol
                if until_unfolded:
                    a1, a2 = x[ft[:, 1]] - x[ft[:, 0]], x[ft[:, 2]] - x[ft[:, 0]]
                    folded = np.bincount(gt, weights=(_cross(a1, a2) * sign <= 0), minlength=G) > 0
                    moving &= folded
                    if not moving.any():
                        break
            return x.reshape(G, V, 2)
        return step
