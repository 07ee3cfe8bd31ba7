"""Shape context descriptors (Belongie, Malik & Puzicha 2002) and their chi-square cost, batched.

A point's shape context is the log-polar histogram of where the other points of its shape lie
relative to it. Distances are divided by the shape's mean pairwise distance, so the descriptor is
invariant to translation and scale; with ``rotation_invariant=True`` angles are measured from each
point's contour tangent, so it is invariant to rotation too.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from ..core.checks import as_tensor, check_finite, check_shape, has_values
from ..core.errors import InputError

__all__ = ["shape_context", "contour_tangents", "chi2_cost", "mean_pairwise_distance"]

_TINY = 1e-12


def _check_points(points, name: str, min_points: int = 2) -> torch.Tensor:
    points = as_tensor(points, name)
    if not points.is_floating_point():
        points = points.to(torch.get_default_dtype())
    check_shape(points, name, ("B", "N", 2))
    if points.shape[1] < min_points:
        raise InputError(f"{name}: expected at least {min_points} points per shape, got {points.shape[1]}")
    check_finite(points, name)
    return points


def mean_pairwise_distance(points: torch.Tensor) -> torch.Tensor:
    """Mean Euclidean distance between distinct points of each shape.

    Args:
        points: ``(B, N, 2)`` point sets, N >= 2.

    Returns:
        ``(B,)`` mean over the N(N-1) ordered pairs i != j.
    """
    points = _check_points(points, "points")
    return _mean_pairwise_distance(torch.cdist(points, points))


def _mean_pairwise_distance(dist: torch.Tensor) -> torch.Tensor:
    n = dist.shape[-1]
    return dist.sum(dim=(-2, -1)) / (n * (n - 1))


def _signed_area(points: torch.Tensor) -> torch.Tensor:
    # Shoelace formula in raw (x, y); with y down, a contour counter-clockwise on screen is negative.
    x, y = points[..., 0], points[..., 1]
    return 0.5 * (x * y.roll(-1, dims=-1) - x.roll(-1, dims=-1) * y).sum(-1)


def contour_tangents(points) -> torch.Tensor:
    """Unit tangents of closed contours, by central differences of the neighbours.

    The sign is resolved so that tangents point along the counter-clockwise (as seen on screen)
    direction of travel whatever order the points come in: a clockwise contour gets the same
    tangents as its reversed, counter-clockwise copy. Points whose neighbours coincide get the
    tangent of the chord to the next distinct neighbour (falling back to ``(1, 0)``).

    Convention: pixels, x right, y down; the contour is closed (point N-1 neighbours point 0).

    Args:
        points: ``(B, N, 2)`` closed contours, N >= 3.

    Returns:
        ``(B, N, 2)`` unit tangents.
    """
    points = _check_points(points, "points", min_points=3)
    t = points.roll(-1, dims=1) - points.roll(1, dims=1)
    # Fallbacks for duplicated neighbours: forward, then backward differences.
    for alt in (points.roll(-1, dims=1) - points, points - points.roll(1, dims=1)):
        small = t.norm(dim=-1, keepdim=True) <= _TINY
        t = torch.where(small, alt, t)
    norm = t.norm(dim=-1, keepdim=True)
    t = torch.where(norm > _TINY, t / norm.clamp_min(_TINY), torch.tensor([1.0, 0.0], dtype=t.dtype, device=t.device))
    # Screen counter-clockwise means negative raw shoelace area (y down); flip clockwise contours.
    sign = torch.where(_signed_area(points) > 0, -1.0, 1.0).to(t.dtype)
    return t * sign[:, None, None]


def shape_context(points, n_radial: int = 5, n_angular: int = 12, r_inner: float = 0.125, r_outer: float = 2.0,
                  rotation_invariant: bool = False, tangents=None) -> torch.Tensor:
    """Log-polar shape context histograms of every point of every shape.

    For point i, the other points j != i are binned by ``r = |p_j - p_i| / mean pairwise distance``
    into ``n_radial`` log-spaced rings (Belongie's: edges ``logspace(r_inner, r_outer, n_radial)``,
    the innermost ring is the disk r < r_inner; points with r >= r_outer are not counted; with one
    ring, it is the disk r < r_outer) and by the angle of
    ``p_j - p_i`` into ``n_angular`` equal sectors. Bin index is ``radial * n_angular + angular``.
    Each histogram is divided by its count, so it sums to 1 (a point that sees no other point
    within ``r_outer`` keeps an all-zero histogram).

    Convention: pixels, x right, y down; angles are ``atan2(dy, dx)`` in [0, 2 pi), i.e. clockwise
    on screen from +x, or, with ``rotation_invariant``, from each point's tangent.

    Args:
        points: ``(B, N, 2)`` point sets (closed contours when ``rotation_invariant`` and no
            ``tangents`` are given).
        n_radial: radial bins (Belongie et al.: 5; the cartoon paper: 8).
        n_angular: angular bins (Belongie et al.: 12; the cartoon paper: 4).
        r_inner: inner radius, in units of the mean pairwise distance.
        r_outer: outer radius, in units of the mean pairwise distance.
        rotation_invariant: measure angles relative to each point's tangent.
        tangents: ``(B, N, 2)`` tangent directions to use with ``rotation_invariant``; None computes
            them with :func:`contour_tangents`.

    Returns:
        ``(B, N, n_radial * n_angular)`` histograms, in the dtype of ``points``.

    Example:
        >>> pts = torch.rand(2, 50, 2) * 100
        >>> shape_context(pts).shape
        torch.Size([2, 50, 60])
    """
    points = _check_points(points, "points", min_points=3 if rotation_invariant and tangents is None else 2)
    _check_bins(n_radial, n_angular, r_inner, r_outer)
    if tangents is not None:
        tangents = as_tensor(tangents, "tangents", dtype=points.dtype)
        check_shape(tangents, "tangents", (points.shape[0], points.shape[1], 2))
        check_finite(tangents, "tangents")
    counts = _sc_counts(points, n_radial, n_angular, r_inner, r_outer, rotation_invariant, tangents)
    return _normalise(counts, points.dtype)


def _check_bins(n_radial, n_angular, r_inner, r_outer) -> None:
    for name, v in (("n_radial", n_radial), ("n_angular", n_angular)):
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise InputError(f"{name}: expected an integer >= 1, got {v!r}")
    if not (r_inner > 0 and r_outer > r_inner):
        raise InputError(f"r_inner, r_outer: expected 0 < r_inner < r_outer, got r_inner={r_inner}, r_outer={r_outer}")


def _normalise(counts: torch.Tensor, dtype=None) -> torch.Tensor:
    """Histograms ``(B, N, D)`` from the ``(B, N, D + 1)`` counts of :func:`_sc_counts`."""
    counts = counts[..., :-1].to(dtype or torch.get_default_dtype())
    return counts / counts.sum(-1, keepdim=True).clamp_min(1.0)


def _sc_counts(points: torch.Tensor, n_radial: int, n_angular: int, r_inner: float, r_outer: float,
               rotation_invariant: bool, tangents=None) -> torch.Tensor:
    """``(B, N, n_radial * n_angular + 1)`` int64 bin counts of :func:`shape_context`, no input checks.

    The last column (the spare bin of out-of-range pairs and i == j) is zeroed.
    """
    B, N, _ = points.shape

    # Pairwise offsets p_j - p_i as separate x and y planes (cheaper than a (B, N, N, 2) tensor).
    dx = points[:, None, :, 0] - points[:, :, None, 0]
    dy = points[:, None, :, 1] - points[:, :, None, 1]
    dist = torch.hypot(dx, dy)
    mean = _mean_pairwise_distance(dist).clamp_min(_TINY)

    # Ring edges logspace(r_inner, r_outer, n_radial): ring 0 is r < r_inner, ring k holds
    # edge[k-1] <= r < edge[k], and r >= r_outer is not counted (ring n_radial). One ring: r < r_outer.
    # The ring index is computed from log r directly (one pass, no search).
    idx_dtype = torch.int32 if B * N * (n_radial * n_angular + 1) < 2 ** 31 else torch.int64
    log_r = torch.log(dist / mean[:, None, None])  # -inf on the diagonal, overwritten below
    if n_radial == 1:
        r_bin = (log_r >= math.log(r_outer)).to(idx_dtype)
    else:
        step = (math.log(r_outer) - math.log(r_inner)) / (n_radial - 1)
        r_bin = log_r.sub_(math.log(r_inner)).div_(step).floor_().add_(1).clamp_(0, n_radial).to(idx_dtype)

    theta = torch.atan2(dy, dx)
    if rotation_invariant:
        if tangents is None:
            tangents = contour_tangents(points)
        theta = torch.remainder(theta - torch.atan2(tangents[..., 1], tangents[..., 0])[:, :, None], 2 * math.pi)
    else:  # atan2 lies in [-pi, pi]: remainder(theta, 2 pi) is theta + 2 pi where negative (same rounding)
        theta += (theta < 0) * (2 * math.pi)
    a_bin = theta.mul_(n_angular / (2 * math.pi)).to(idx_dtype).clamp_(0, n_angular - 1)

    n_bins = n_radial * n_angular
    # Out-of-range pairs and i == j go to one spare bin per point, dropped below (no masked copy).
    flat = r_bin.mul_(n_angular).add_(a_bin)  # in place: r_bin is not needed any more
    flat.masked_fill_(flat >= n_bins, n_bins)
    flat.diagonal(dim1=1, dim2=2).fill_(n_bins)
    flat.add_(torch.arange(B * N, dtype=idx_dtype, device=flat.device).view(B, N, 1) * (n_bins + 1))
    if has_values(flat):
        counts = torch.bincount(flat.view(-1), minlength=B * N * (n_bins + 1)).view(B, N, n_bins + 1)
    else:  # meta (shape-only runs): bincount's size depends on the values, scatter_add's does not
        idx = flat.view(-1)
        counts = torch.zeros(B * N * (n_bins + 1), dtype=torch.int64, device=flat.device).scatter_add_(
            0, idx.long(), torch.ones_like(idx, dtype=torch.int64)).view(B, N, n_bins + 1)
    counts[..., n_bins] = 0
    return counts


_CHI2_CHUNK = 1 << 18  # distinct (bin, count) rows times M per chunk of pairs (~2 MB of float32)


def _chi2_counts(counts: torch.Tensor, inv_h2_t: torch.Tensor, top: torch.Tensor) -> torch.Tensor:
    """Chi-square cost of count histograms ``counts`` (normalised here) against histograms ``h2``, on the CPU.

    The same values as :func:`chi2_cost` of the normalised histograms (to round-off), computed
    sparsely: ``chi2 = 0.5 (sum a + sum b) - 2 sum_k a_k b_k / (a_k + b_k)``, where only bins with
    ``a_k > 0`` contribute to the last sum. A 150-point shape context has about 20 non-zero bins
    of 60, and the points that see every other point (row total N - 1, the usual case) share few
    distinct (bin, count) pairs (about 600 among 3200 non-zeros), so each term
    ``-2 a b / (a + b) = -2 / (1/a + 1/b)`` is computed once per distinct pair (rows of other
    totals get their own) against all M dst histograms, and summed per src point by
    ``embedding_bag`` (a gather-sum): about 10x less arithmetic than the dense ``(N, M, D)``
    form. The bookkeeping runs in numpy (cheap small ops).

    Args:
        counts: ``(B, N, D + 1)`` int64 bin counts with a zero last column (the spare bin of
            :func:`_sc_counts`); each count and row total below N.
        inv_h2_t: ``(B, D, M)`` contiguous ``1 / h2`` (``inf`` where 0), transposed.
        top: ``(B, 1, M)`` ``0.5 * (1 + sum b)``, the cost of a src point with a non-empty histogram
            when no bin is shared.

    Returns:
        ``(B, N, M)`` costs in the dtype of ``inv_h2_t``, clamped below at 0.
    """
    B, N, D1 = counts.shape
    D = D1 - 1
    M = inv_h2_t.shape[2]
    dt = inv_h2_t.dtype
    cnt = counts.numpy()
    hb = inv_h2_t.numpy()
    npdt = hb.dtype
    acc = torch.empty(B, N, M, dtype=dt)
    flat_all = cnt.reshape(B, -1)
    step = max(1, _CHI2_CHUNK // (600 * M // 4))

    def chunk(b0: int) -> None:
        b1 = min(B, b0 + step)
        nb = b1 - b0
        flat = flat_all[b0:b1].reshape(-1)
        nz = np.flatnonzero(flat)  # ascending: grouped by src point
        c = flat[nz]
        row = nz // D1  # (b - b0) * N + i
        per_row = np.bincount(row, minlength=nb * N)
        total = np.bincount(row, weights=c, minlength=nb * N).astype(np.int64)
        bk = (row // N) * D + (nz - row * D1)  # (b - b0) * D + bin
        tot = total[row]
        full = tot == N - 1
        key = bk * N + c
        mark = np.zeros(nb * D * N, dtype=bool)
        mark[key[full]] = True
        uniq = np.flatnonzero(mark)
        inv = (np.cumsum(mark) - 1)[key]
        other = np.flatnonzero(~full)
        inv_a = npdt.type(N - 1) / (uniq % N).astype(npdt)
        src_rows = uniq // N
        if other.size:  # rows of other totals: distinct (b, bin, total, count) by a sort
            u2, inv2 = np.unique((bk[other] * N + tot[other]) * N + c[other], return_inverse=True)
            inv[other] = uniq.size + inv2.reshape(-1)
            c2, rest = u2 % N, u2 // N
            inv_a = np.concatenate([inv_a, (rest % N).astype(npdt) / c2.astype(npdt)])
            src_rows = np.concatenate([src_rows, rest // N])
        terms = hb[b0:b1].reshape(nb * D, M)[src_rows]
        terms += inv_a[:, None]
        np.divide(npdt.type(-2.0), terms, out=terms)  # -2 a b / (a + b); -0 where b = 0
        offsets = np.cumsum(per_row) - per_row
        acc[b0:b1] = torch.nn.functional.embedding_bag(
            torch.from_numpy(inv), torch.from_numpy(terms), torch.from_numpy(offsets), mode="sum").view(nb, N, M)
        # Empty src histograms: cost 0.5 * sum b instead of 0.5 * (1 + sum b).
        empty = np.flatnonzero(per_row == 0)
        if empty.size:
            acc.view(B * N, M)[b0 * N + torch.from_numpy(empty)] -= 0.5

    starts = range(0, B, step)
    workers = min(len(starts), torch.get_num_threads(), 4)
    if workers > 1:  # numpy and embedding_bag release the GIL on these sizes
        from ..core.threads import shared_pool

        list(shared_pool().map(chunk, starts))
    else:
        for b0 in starts:
            chunk(b0)
    return acc.add_(top).clamp_(min=0)


def chi2_cost(h1, h2) -> torch.Tensor:
    """Chi-square statistic between every pair of histograms: ``0.5 * sum_k (a_k - b_k)^2 / (a_k + b_k)``.

    Bins where both histograms are 0 contribute 0. For histograms that sum to 1 the cost lies in
    [0, 1]. Computed bin by bin as ``0.5 * (sum a + sum b) - 2 * sum_k a_k b_k / (a_k + b_k)`` so
    that no ``(B, N, M, D)`` tensor is built. Differentiable in ``h1`` and ``h2`` where a + b > 0.

    Args:
        h1: ``(B, N, D)`` non-negative histograms.
        h2: ``(B, M, D)`` non-negative histograms.

    Returns:
        ``(B, N, M)`` costs.
    """
    h1 = as_tensor(h1, "h1")
    h2 = as_tensor(h2, "h2")
    if not h1.is_floating_point():
        h1 = h1.to(torch.get_default_dtype())
    h2 = h2.to(h1.dtype)
    b = check_shape(h1, "h1", ("B", "N", "D"))
    check_shape(h2, "h2", (b["B"], "M", b["D"]))
    check_finite(h1, "h1")
    check_finite(h2, "h2")
    if has_values(h1) and has_values(h2) and (bool((h1 < 0).any()) or bool((h2 < 0).any())):
        raise InputError("h1, h2: expected non-negative histograms, got negative values")
    return _chi2(h1, h2)


def _chi2(h1: torch.Tensor, h2: torch.Tensor) -> torch.Tensor:
    B, N, D = h1.shape
    M = h2.shape[1]
    base = 0.5 * (h1.sum(-1)[:, :, None] + h2.sum(-1)[:, None, :])
    if h1.requires_grad or h2.requires_grad:
        acc = torch.zeros(B, N, M, dtype=h1.dtype, device=h1.device)
        for k in range(D):
            x, y = h1[:, :, k, None], h2[:, None, :, k]
            s = x + y
            acc = acc + torch.where(s > 0, x * y / torch.where(s > 0, s, torch.ones_like(s)), torch.zeros_like(s))
        return base - 2 * acc
    tiny = torch.finfo(h1.dtype).tiny * 1e4
    sa, sb = h1.sum(-1)[:, :, None], h2.sum(-1)[:, None, :]
    base = 0.5 * sb - 1.5 * sa  # 0.5 (Sa + Sb) - 2 Sa
    top = 0.5 * (sa + sb)  # the cost lies in [0, top]; clamp round-off into it
    out = torch.empty(B, N, M, dtype=h1.dtype, device=h1.device)
    budget = 1 << 21  # elements of the temporaries (8 MB in float32)
    # sum_k ab/(a+b) = sum a - sum_k a^2/(a+b); a tiny offset on b keeps a + b > 0 where both are 0
    # (the term is then 0^2/tiny = 0).
    if N * M * D <= budget:
        # Small shapes: a few whole (b, D, N, M) blocks at a time; bins first, so the sum over
        # bins adds contiguous (N, M) planes (faster than reducing a short innermost axis).
        chunk = max(1, budget // (N * M * D))
        a_t = h1.transpose(1, 2).contiguous()  # (B, D, N)
        a2_t = a_t * a_t
        b_t = (h2 + tiny).transpose(1, 2).contiguous()  # (B, D, M)
        for s0 in range(0, B, chunk):
            s1 = min(B, s0 + chunk)
            s_buf = a_t[s0:s1, :, :, None] + b_t[s0:s1, :, None, :]
            torch.div(a2_t[s0:s1, :, :, None], s_buf, out=s_buf)
            torch.add(base[s0:s1], s_buf.sum(1), alpha=2, out=out[s0:s1])
        return torch.minimum(out.clamp_(min=0), top, out=out)
    # Large shapes: bin by bin over contiguous per-bin rows, two passes per bin over reused buffers.
    a_t = h1.transpose(1, 2).contiguous()  # (B, D, N)
    a2_t = a_t * a_t
    b_t = (h2 + tiny).transpose(1, 2).contiguous()
    chunk = max(1, budget // (4 * N * M))
    for s0 in range(0, B, chunk):
        s1 = min(B, s0 + chunk)
        acc = torch.zeros(s1 - s0, N, M, dtype=h1.dtype, device=h1.device)
        s_buf = torch.empty_like(acc)
        for k in range(D):
            torch.add(a_t[s0:s1, k, :, None], b_t[s0:s1, k, None, :], out=s_buf)
            acc.addcdiv_(a2_t[s0:s1, k, :, None].expand_as(s_buf), s_buf)
        torch.add(base[s0:s1], acc, alpha=2, out=out[s0:s1])
    return torch.minimum(out.clamp_(min=0), top, out=out)
