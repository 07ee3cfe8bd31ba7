"""Compiled CPU kernels (numba) for the Hungarian path of :func:`~torchretarget.match.match_shapes`.

The torch ops in :mod:`.shape_context`, :mod:`.assign` and :mod:`~torchretarget.warp.tps` stay the
reference, the differentiable path and the GPU path. On the CPU, without gradients, one pair of
150-point shapes makes a few hundred small tensor ops per round whose dispatch costs more than
their arithmetic, and an exact assignment (augmenting paths) is sequential anyway; so the whole
iteration of one pair (descriptors, chi-square and locality cost, assignment, TPS fit and warp,
every round) runs here as one compiled call that releases the GIL, and the pairs of a clip are
shared over a few threads: 3x faster than the torch path for one pair, 4.5x for a clip.

Same definitions as the torch ops (tests check they agree); what differs only matters on exact
ties: ring and sector boundaries are found by comparisons in float32 (squared distances against
squared ring edges, a monotone pseudo-angle against the sectors' boundaries) instead of ``log``
and ``atan2``, and the assignment is solved sparsely (:func:`_assign_with_dummies`), so among
equally cheap matchings it may pick another one than scipy.

Compiled on first use (about 20 s) and cached on disk next to this file (``cache=True``; numba
falls back to a user cache folder where that is read-only); ``available()`` is False when numba
cannot be imported, and callers then use the torch path.
"""
from __future__ import annotations

import math
import os

import numpy as np

from ..core.jit import available, njit

__all__ = ["available", "match_pair"]


def will_compile() -> bool:
    """Whether the next :func:`match_pair` call compiles (no up-to-date cache on disk): a guess for messages."""
    if not available() or match_pair.signatures:
        return False
    try:  # numba's cache index; stale when older than this file
        index = match_pair._cache._cache_file._index_path
        return not os.path.exists(index) or os.path.getmtime(index) < os.path.getmtime(__file__)
    except Exception:  # numba internals moved: no message rather than a wrong one
        return False


@njit(fastmath={"reassoc"})  # a float reduction reordered so it vectorises (round-off only)
def _min_of(a, n):
    """``min(a[:n])`` of finite values (reordered: it vectorises)."""
    lo = np.inf
    for k in range(n):
        lo = min(lo, a[k])
    return lo


@njit(fastmath={"reassoc"})  # a float reduction reordered so it vectorises (round-off only)
def _sum_of_roots(a):
    """``sum(sqrt(a))``."""
    t = 0.0
    for i in range(a.shape[0]):
        t += math.sqrt(a[i])
    return t


# --------------------------------------------------------------------------------------------
# Shape context
# --------------------------------------------------------------------------------------------

@njit
def _pseudo_angle(dx, dy):
    """A number in [0, 4) increasing with atan2(dy, dx) taken in [0, 2 pi); (0, 0) gives 0."""
    s = abs(dx) + abs(dy)
    if s == 0.0:
        return 0.0
    if dy >= 0.0:
        return 1.0 - dx / s  # [0, 2]: 0 at +x, 1 at +y, 2 at -x
    return 3.0 + dx / s  # (2, 4)


@njit
def _sector_bounds(n_angular):
    """Pseudo-angles of the sector boundaries ``2 pi k / n_angular``, k = 1..n_angular-1.

    The sector of an offset is the number of boundaries its pseudo-angle reaches.
    """
    bounds = np.empty(max(n_angular - 1, 0))
    for k in range(1, n_angular):
        a = 2.0 * math.pi * k / n_angular
        bounds[k - 1] = _pseudo_angle(math.cos(a), math.sin(a))
        # Axis-aligned boundaries are exact: cos/sin round-off must not move them.
        if 4 * k == n_angular:
            bounds[k - 1] = 1.0
        elif 2 * k == n_angular:
            bounds[k - 1] = 2.0
        elif 4 * k == 3 * n_angular:
            bounds[k - 1] = 3.0
    return bounds


@njit
def _tangents(p, out):
    """Unit tangents of the closed contour ``p`` (n, 2) into ``out``, as ``contour_tangents``."""
    n = p.shape[0]
    area = 0.0
    for i in range(n):
        k = (i + 1) % n
        area += p[i, 0] * p[k, 1] - p[k, 0] * p[i, 1]
    sign = -1.0 if 0.5 * area > 0.0 else 1.0  # screen counter-clockwise = negative raw area
    for i in range(n):
        nx_, px_ = (i + 1) % n, (i - 1) % n
        tx, ty = p[nx_, 0] - p[px_, 0], p[nx_, 1] - p[px_, 1]
        if math.hypot(tx, ty) <= 1e-12:
            tx, ty = p[nx_, 0] - p[i, 0], p[nx_, 1] - p[i, 1]
        if math.hypot(tx, ty) <= 1e-12:
            tx, ty = p[i, 0] - p[px_, 0], p[i, 1] - p[px_, 1]
        nrm = math.hypot(tx, ty)
        if nrm > 1e-12:
            out[i, 0], out[i, 1] = sign * tx / nrm, sign * ty / nrm
        else:
            out[i, 0], out[i, 1] = sign, 0.0


@njit
def _histograms(p, n_radial, n_angular, r_inner, r_outer, rotation_invariant, bounds, out, totals):
    """Shape context bin counts of ``p`` (n, 2) into ``out`` (n, n_radial * n_angular), row sums into ``totals``.

    Same bins as :func:`~torchretarget.match.shape_context.shape_context` (which divides each
    row by its total). Offsets and comparisons run in float32 (twice the vector width; a bin
    can only differ on a boundary tie). Without rotation invariance and with an even number of
    sectors, each pair is binned once: ``j`` seen from ``i`` is half a turn from ``i`` seen
    from ``j``, in the same ring.
    """
    n = p.shape[0]
    D = n_radial * n_angular
    dist = np.empty((n, n), dtype=np.float32)  # squared distances
    px, py = np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1])
    d2 = np.empty(n)
    total = 0.0
    for i in range(n):
        for j in range(n):
            dx, dy = px[j] - px[i], py[j] - py[i]
            d2[j] = dx * dx + dy * dy
        total += _sum_of_roots(d2)
        dist[i, :] = d2
    mean = max(total / (n * (n - 1)), 1e-12)
    # Ring k (k < n_radial) holds edge[k-1] <= r < edge[k], edge = logspace(r_inner, r_outer).
    edges = np.empty(n_radial, dtype=np.float32)  # as squared distances
    for k in range(n_radial):
        if n_radial == 1 or k == n_radial - 1:
            e = r_outer * mean
        else:
            step = (math.log(r_outer) - math.log(r_inner)) / (n_radial - 1)
            e = math.exp(math.log(r_inner) + k * step) * mean
        edges[k] = e * e
    b32 = bounds.astype(np.float32)
    x, y = px.astype(np.float32), py.astype(np.float32)
    tan = np.empty((n, 2))
    if rotation_invariant:
        _tangents(p, tan)
    half = n_angular // 2 if (n_angular % 2 == 0 and not rotation_invariant) else 0
    q = np.empty(n, dtype=np.float32)
    ring = np.empty(n, dtype=np.int32)
    sector = np.empty(n, dtype=np.int32)
    mine = np.empty(n, dtype=np.int32)
    theirs = np.empty(n, dtype=np.int32)
    hist = np.zeros((n, D + 1), dtype=np.int32)
    one, three, zero = np.float32(1.0), np.float32(3.0), np.float32(0.0)
    for i in range(n):
        c, s = one, zero
        if rotation_invariant:
            c, s = np.float32(tan[i, 0]), np.float32(tan[i, 1])
        # Bins of the j >= j0 in passes that vectorise (one per ring edge and per sector
        # boundary: comparisons counted, no branches, no lookups; a loop per pair with its
        # branches was 4x slower), over views that start at j0 (loops from a variable start
        # did not vectorise).
        j0 = i + 1 if half else 0
        m = n - j0
        xi, yi = x[i], y[i]
        xs, ys, di = x[j0:], y[j0:], dist[i, j0:]
        for j in range(m):
            dx, dy = xs[j] - xi, ys[j] - yi
            u, w = dx * c + dy * s, dy * c - dx * s  # the offset in the tangent's frame
            den = abs(u) + abs(w)
            t = u / (den if den > zero else one)
            # pseudo-angle in [0, 4); 0 for a coincident point, as atan2(0, 0) = 0
            q[j] = (one - t if w >= zero else three + t) if den > zero else zero
            ring[j] = 0
            sector[j] = 0
        for k in range(n_radial):
            e = edges[k]
            for j in range(m):
                ring[j] += np.int32(di[j] >= e)
        for k in range(n_angular - 1):
            bk = b32[k]
            for j in range(m):
                sector[j] += np.int32(q[j] >= bk)
        for j in range(m):  # bin D: r >= r_outer
            mine[j] = min(ring[j] * n_angular + sector[j], D)
        hi = hist[i]
        if half:
            for j in range(m):  # the same pair seen from j: half a turn on (none for a coincident point)
                back = sector[j] + half * (q[j] != zero or di[j] != zero)
                theirs[j] = min(ring[j] * n_angular + back - n_angular * (back >= n_angular), D)
            for j in range(m):
                hi[mine[j]] += 1
                hist[j0 + j, theirs[j]] += 1
        else:
            for j in range(n):
                hi[mine[j]] += 1
            hi[mine[i]] -= 1  # not the point itself
    for i in range(n):
        totals[i] = n - 1 - hist[i, D]
        for k in range(D):
            out[i, k] = hist[i, k]
    return mean


# --------------------------------------------------------------------------------------------
# Cost and assignment
# --------------------------------------------------------------------------------------------

@njit
def _cost(counts, totals, hb_t, sb, ax, ay, bx, by, loc_scale, threshold, acc, ptr, cols, vals):
    """Matching costs ``chi2 + loc_scale * |(ax_i, ay_i) - (bx_j, by_j)|`` below ``threshold``, as row lists.

    ``chi2`` of the histograms ``counts / totals`` (n, D) against the normalised histograms
    ``hb_t`` (D, m, transposed, float32; row sums ``sb``). Out: ``acc`` (n, m) float32, the sums
    of :func:`_chi2_of` (which gives ``chi2`` from them); the pairs of each row i cheaper than
    ``threshold`` as ``cols[ptr[i]:ptr[i+1]]`` and ``vals[...]``, each row's list ending with
    its dummy column ``m + i`` at ``threshold`` (for :func:`_assign_with_dummies`); ``cols``
    and ``vals`` need room for ``n * (m + 1) + 1`` entries.

    ``chi2 = 0.5 (sum a + sum b) - 2 sum_k a_k b_k / (a_k + b_k)``, the last sum over the bins
    where ``a_k > 0`` (a third of them at 150 points), clamped to ``[0, 0.5 (sum a + sum b)]``
    like the torch op. Most rows share one total (every other point within ``r_outer``), and in
    a bin their counts take few values, so each term row ``a b_k / (a + b_k)`` over all m is
    computed once per (bin, count) for that total and added to every row that has it: about 5x
    fewer divisions, which set the pace here; terms are summed in float32 (half the memory
    traffic of the row sums; the torch op's default dtype too).
    """
    n, D = counts.shape
    m = hb_t.shape[1]
    # The most common row total.
    freq = np.zeros(n + 1, dtype=np.int64)
    for i in range(n):
        freq[int(totals[i])] += 1
    t0 = 1
    for t in range(1, n + 1):
        if freq[t] > freq[t0]:
            t0 = t
    acc[:, :] = 0.0
    buf = np.empty((n + 1, m), dtype=np.float32)
    stamp = np.full(n + 1, -1, dtype=np.int64)
    for k in range(D):
        row = hb_t[k]
        for i in range(n):
            c = counts[i, k]
            if c == 0.0:
                continue
            acc_i = acc[i]
            if totals[i] == t0:
                ci = int(c)
                term = buf[ci]
                if stamp[ci] != k:
                    a = np.float32(c / t0)
                    for j in range(m):
                        term[j] = a * row[j] / (a + row[j])
                    stamp[ci] = k
                for j in range(m):
                    acc_i[j] += term[j]
            else:
                a = np.float32(c / totals[i])
                for j in range(m):
                    acc_i[j] += a * row[j] / (a + row[j])
    row = np.empty(m)
    e = 0
    for i in range(n):
        sa = 1.0 if totals[i] > 0 else 0.0
        acc_i = acc[i]
        for j in range(m):
            dx, dy = ax[i] - bx[j], ay[i] - by[j]
            row[j] = _chi2_of(acc_i[j], sa, sb[j]) + loc_scale * math.sqrt(dx * dx + dy * dy)
        ptr[i] = e
        for j in range(m):  # branch-free compaction: a third kept, unpredictably
            cols[e] = j
            vals[e] = row[j]
            e += row[j] < threshold
        cols[e] = m + i
        vals[e] = threshold
        e += 1
    ptr[n] = e


@njit
def _chi2_of(acc, sa, sb):
    """Chi-square from ``acc = sum_k a_k b_k / (a_k + b_k)`` and the histogram sums, clamped to [0, top]."""
    top = 0.5 * (sa + sb)
    return min(max(top - 2.0 * acc, 0.0), top)


@njit
def _assign_with_dummies(ptr, cols, vals, M, col4row):
    """Optimal matching of rows to columns or to a dummy each, over the pairs cheaper than ``threshold``.

    Minimises ``sum of matched cost[i, j] + threshold * (rows matched to their dummy)``, the
    problem :func:`~torchretarget.match.assign.hungarian_match` solves on the dense clipped
    matrix ``min(cost, threshold)`` (``threshold = 2 * outlier_cost``), here as a sparse one:
    row i may take column j where ``cost[i, j] < threshold``, or its own dummy column ``M + i``
    at ``threshold``; columns may stay unmatched. The pairs come as row lists from
    :func:`_cost` (``ptr``, ``cols``, ``vals``, each row's dummy last). About a fifth of the
    pairs are that cheap at 150 points, and a search ends at the nearest free column, the start
    row's own dummy at the latest, so searches are short (the dense matrix's flat, clipped part
    made them long: 4x slower).

    Jonker & Volgenant's shortest augmenting paths over the rows' pair lists (the augmentation
    step as in scipy's ``linear_sum_assignment``, Crouse 2016): rows first take their cheapest
    column where it is free, then each free row is matched by Dijkstra over reduced costs.
    Column duals start at 0 and only decrease, so columns left unmatched keep dual 0, which
    makes the rectangular solution optimal (a warm start from the previous round's duals would
    break that, and the searches are short enough without one).

    Returns False only if the search failed (cannot happen: every row has its dummy). On return
    ``col4row[i]`` is row i's column, ``>= M`` for its dummy.
    """
    N = ptr.shape[0] - 1
    nc = M + N
    v = np.zeros(nc)
    row4col = np.full(nc, -1, dtype=np.int64)
    col4row[:] = -1
    # Each row's cheapest column, taken where free (LAPJV's augmenting row reduction left half
    # as many rows to search for, but cost more than it saved).
    u = np.empty(N)
    for i in range(N):
        lo, best = np.inf, -1
        for e in range(ptr[i], ptr[i + 1]):
            r = vals[e] - v[cols[e]]
            if r < lo:
                lo, best = r, cols[e]
        u[i] = lo
        if row4col[best] < 0:
            row4col[best] = i
            col4row[i] = best
    shortest = np.full(nc, np.inf)
    path = np.empty(nc, dtype=np.int64)
    settled = np.zeros(nc, dtype=np.bool_)
    todo = np.empty(nc, dtype=np.int64)  # reached, not settled
    tval = np.empty(nc)  # their distances, contiguous: the minimum search vectorises
    pos = np.empty(nc, dtype=np.int64)  # where a reached column sits in todo
    reached = np.empty(nc, dtype=np.int64)
    done = np.empty(nc, dtype=np.int64)  # settled columns, in order
    rows = np.empty(N, dtype=np.int64)  # rows visited
    for cur in range(N):
        if col4row[cur] >= 0:
            continue
        n_todo = n_reached = n_done = n_rows = 0
        min_val = 0.0
        i = cur
        sink = -1
        while sink < 0:
            rows[n_rows] = i
            n_rows += 1
            base = min_val - u[i]
            for e in range(ptr[i], ptr[i + 1]):
                j = cols[e]
                if settled[j]:
                    continue
                r = base + vals[e] - v[j]
                if r < shortest[j]:
                    if shortest[j] == np.inf:
                        pos[j] = n_todo
                        todo[n_todo] = j
                        n_todo += 1
                        reached[n_reached] = j
                        n_reached += 1
                    shortest[j] = r
                    tval[pos[j]] = r
                    path[j] = i
            if n_todo == 0:
                return False
            # The closest reached column; among ties a free one ends the search.
            lo = _min_of(tval, n_todo)
            k_best = -1
            for k in range(n_todo):
                if tval[k] == lo:
                    if row4col[todo[k]] < 0:
                        k_best = k
                        break
                    if k_best < 0:
                        k_best = k
            j = todo[k_best]
            n_todo -= 1
            todo[k_best] = todo[n_todo]
            tval[k_best] = tval[n_todo]
            pos[todo[k_best]] = k_best
            settled[j] = True
            done[n_done] = j
            n_done += 1
            min_val = lo
            if row4col[j] < 0:
                sink = j
            else:
                i = row4col[j]
        # Dual update, then flip the path.
        u[cur] += min_val
        for k in range(1, n_rows):
            i = rows[k]
            u[i] += min_val - shortest[col4row[i]]
        for k in range(n_done):
            j = done[k]
            v[j] -= min_val - shortest[j]
        j = sink
        while True:
            i = path[j]
            row4col[j] = i
            nxt = col4row[i]
            col4row[i] = j
            j = nxt
            if i == cur:
                break
        for k in range(n_reached):
            j = reached[k]
            shortest[j] = np.inf
            settled[j] = False
    return True


# --------------------------------------------------------------------------------------------
# Thin-plate spline
# --------------------------------------------------------------------------------------------

@njit
def _tps_kernel_matrix(q, K):
    """``K[i, j] = U(|q_i - q_j|^2)``, ``U(d2) = d2 log d2`` (0 at 0), of normalised points ``q``."""
    n = q.shape[0]
    for i in range(n):
        K[i, i] = 0.0
        for j in range(i + 1, n):
            dx, dy = q[i, 0] - q[j, 0], q[i, 1] - q[j, 1]
            d2 = dx * dx + dy * dy
            val = d2 * math.log(d2) if d2 > 0.0 else 0.0
            K[i, j] = val
            K[j, i] = val


@njit
def _tps_fit(K, q, targets, active, lam, sol):
    """Regularised TPS on the active points; ``sol`` (n + 3, 2) = [w; a] in normalised units.

    The system ``[[K_SS + lam I, P_S], [P_S^T, 0]]`` of the active set S, the same spline as the
    torch fit with weight 0 outside S (``w = 0`` there). Returns False if it is singular.
    """
    n = q.shape[0]
    S = np.flatnonzero(active)
    k = S.shape[0]
    A = np.empty((k + 3, k + 3))
    rhs = np.zeros((k + 3, 2))
    A[k:, k:] = 0.0
    for a in range(k):
        ia = S[a]
        Ka, Aa = K[ia], A[a]
        for b in range(k):
            Aa[b] = Ka[S[b]]
        A[a, a] += lam
        A[a, k] = 1.0
        A[a, k + 1] = q[ia, 0]
        A[a, k + 2] = q[ia, 1]
        A[k, a] = 1.0
        A[k + 1, a] = q[ia, 0]
        A[k + 2, a] = q[ia, 1]
        rhs[a, 0] = targets[ia, 0]
        rhs[a, 1] = targets[ia, 1]
    x = np.linalg.solve(A, rhs)  # LAPACK; raises numpy's LinAlgError on an exactly singular system
    for v in x.ravel():
        if not np.isfinite(v):
            return False
    sol[:, :] = 0.0
    for a in range(k):
        sol[S[a], 0] = x[a, 0]
        sol[S[a], 1] = x[a, 1]
    for c in range(3):
        sol[n + c, 0] = x[k + c, 0]
        sol[n + c, 1] = x[k + c, 1]
    return True


@njit
def _tps_warp(K, q, sol, out):
    """The spline at its own control points (``P a + K w``, in dst units) into ``out`` (n, 2)."""
    n = q.shape[0]
    wx, wy = np.ascontiguousarray(sol[:n, 0]), np.ascontiguousarray(sol[:n, 1])
    for i in range(n):
        out[i, 0] = _dot(K[i], wx) + sol[n, 0] + q[i, 0] * sol[n + 1, 0] + q[i, 1] * sol[n + 2, 0]
        out[i, 1] = _dot(K[i], wy) + sol[n, 1] + q[i, 0] * sol[n + 1, 1] + q[i, 1] * sol[n + 2, 1]


@njit(fastmath={"reassoc"})  # a float reduction reordered so it vectorises (round-off only)
def _dot(a, b):
    t = 0.0
    for k in range(a.shape[0]):
        t += a[k] * b[k]
    return t


# --------------------------------------------------------------------------------------------
# One pair, every round
# --------------------------------------------------------------------------------------------

@njit
def match_pair(src, dst, n_radial, n_angular, r_inner, r_outer, rotation_invariant, outlier_cost, locality, regs,
               indices, warped, kernel, affine, chi_out):
    """The rounds of :func:`~torchretarget.match.match_shapes` (Hungarian) for one pair, in float64.

    Args:
        src: ``(N, 2)``; dst: ``(M, 2)``; regs: ``(R,)`` regulariser per round.
        indices: ``(N,)`` int64 out, -1 for outliers; warped: ``(N, 2)`` out; kernel ``(N, 2)``
            and affine ``(3, 2)`` out: the last spline, as a :class:`~torchretarget.warp.tps.TPS`
            with control points ``src``; chi_out: ``(N,)`` out, the matched chi-square cost (0
            for outliers).

    Returns:
        0 on success; 1 if a TPS system was singular; the number of rounds in which fewer than
        3 points matched (their previous warp kept) is returned as ``-count`` (0 when none).
    """
    N, M = src.shape[0], dst.shape[0]
    D = n_radial * n_angular
    bounds = _sector_bounds(n_angular)
    # dst: descriptors (transposed for the cost loop), their sums and scale, once.
    hd = np.empty((M, D))
    tot_d = np.empty(M)
    _histograms(dst, n_radial, n_angular, r_inner, r_outer, rotation_invariant, bounds, hd, tot_d)
    hd_t = np.empty((D, M), dtype=np.float32)
    sb = np.empty(M)
    for j in range(M):
        inv = 1.0 / tot_d[j] if tot_d[j] > 0 else 0.0
        for k in range(D):
            hd_t[k, j] = hd[j, k] * inv
        sb[j] = 1.0 if tot_d[j] > 0 else 0.0
    dx_, dy_ = np.ascontiguousarray(dst[:, 0]), np.ascontiguousarray(dst[:, 1])
    d2 = np.empty(M)
    dsum = 0.0
    for i in range(M):
        for j in range(M):
            d2[j] = (dx_[j] - dx_[i]) ** 2 + (dy_[j] - dy_[i]) ** 2
        dsum += _sum_of_roots(d2)
    loc_scale = locality / max(dsum / (M * (M - 1)), 1e-12)
    # src in its TPS frame (as torchretarget.warp.tps._frame), and the kernel matrix, once.
    cx, cy = 0.0, 0.0
    for i in range(N):
        cx += src[i, 0]
        cy += src[i, 1]
    cx /= N
    cy /= N
    q2 = 0.0
    for i in range(N):
        q2 += (src[i, 0] - cx) ** 2 + (src[i, 1] - cy) ** 2
    s = max(math.sqrt(2.0 * q2 / (N - 1)), np.finfo(np.float64).tiny ** 0.25)
    q = np.empty((N, 2))
    for i in range(N):
        q[i, 0] = (src[i, 0] - cx) / s
        q[i, 1] = (src[i, 1] - cy) / s
    K = np.empty((N, N))
    _tps_kernel_matrix(q, K)

    col4row = np.empty(N, dtype=np.int64)
    ha = np.empty((N, D))
    tot_a = np.empty(N)
    wx, wy = np.empty(N), np.empty(N)
    acc = np.empty((N, M), dtype=np.float32)
    ptr = np.empty(N + 1, dtype=np.int64)
    cols = np.empty(N * (M + 1) + 1, dtype=np.int64)
    vals = np.empty(N * (M + 1) + 1)
    targets = np.empty((N, 2))
    active = np.empty(N, dtype=np.bool_)
    sol = np.empty((N + 3, 2))
    warped[:, :] = src
    indices[:] = -1
    # Identity spline to start from (kept if the first round has fewer than 3 matches).
    sol[:, :] = 0.0
    sol[N, 0], sol[N, 1] = cx, cy
    sol[N + 1, 0], sol[N + 2, 1] = s, s
    few_rounds = 0
    threshold = 2.0 * outlier_cost
    for rnd in range(regs.shape[0]):
        _histograms(warped, n_radial, n_angular, r_inner, r_outer, rotation_invariant, bounds, ha, tot_a)
        wx[:] = warped[:, 0]
        wy[:] = warped[:, 1]
        _cost(ha, tot_a, hd_t, sb, wx, wy, dx_, dy_, loc_scale, threshold, acc, ptr, cols, vals)
        _assign_with_dummies(ptr, cols, vals, M, col4row)
        n_in = 0
        for i in range(N):
            j = col4row[i]
            if j < M:
                indices[i] = j
                active[i] = True
                targets[i, 0] = dst[j, 0]
                targets[i, 1] = dst[j, 1]
                n_in += 1
            else:
                indices[i] = -1
                active[i] = False
        if n_in < 3:
            few_rounds += 1
            continue
        if not _tps_fit(K, q, targets, active, regs[rnd], sol):
            return 1
        _tps_warp(K, q, sol, warped)
    for i in range(N):
        j = indices[i]
        chi_out[i] = _chi2_of(acc[i, j], 1.0 if tot_a[i] > 0 else 0.0, sb[j]) if j >= 0 else 0.0
    # Back to original units (as torchretarget.warp.tps._to_tps): U(|x'-p'|) = U(|x-p|)/s^2 -
    # log(s^2) |x'-p'|^2, and sum_i w_i |x'-p'_i|^2 = sum_i w_i |p'_i|^2 (sum w = 0, sum w p' = 0).
    s2 = s * s
    for c in range(2):
        wp2 = 0.0
        for i in range(N):
            kernel[i, c] = sol[i, c] / s2
            wp2 += sol[i, c] * (q[i, 0] ** 2 + q[i, 1] ** 2)
        affine[1, c] = sol[N + 1, c] / s
        affine[2, c] = sol[N + 2, c] / s
        affine[0, c] = sol[N, c] - math.log(s2) * wp2 - cx * affine[1, c] - cy * affine[2, c]
    return -few_rounds
