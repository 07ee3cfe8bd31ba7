"""Iterative shape matching of Belongie et al. (2002): match, fit a thin-plate spline, warp, re-match."""
from __future__ import annotations

import math
from typing import NamedTuple, Sequence, Union

import torch

from ..core.checks import as_tensor, check_finite, check_shape
from ..core.errors import ConvergenceError, InputError, warn
from ..warp.tps import TPS, tps_precompute, tps_solve
from ..core.threads import shared_pool, torch_threads
from .assign import _hungarian, _sinkhorn
from .shape_context import (_check_bins, _chi2, _chi2_counts, _mean_pairwise_distance, _normalise, _sc_counts,
                            shape_context)

__all__ = ["ShapeMatch", "match_shapes"]


class ShapeMatch(NamedTuple):
    """Result of :func:`match_shapes`.

    Attributes:
        indices: ``(B, N)`` int64: the dst point matched to each src point, -1 for an outlier (dummy).
        tps: :class:`~torchretarget.warp.tps.TPS` mapping src coordinates to dst coordinates, fitted
            on the final inlier matches with the last regulariser.
        cost: ``(B,)`` mean chi-square descriptor cost of the final matches (1 where none matched).
        inlier_fraction: ``(B,)`` fraction of src points matched to a real dst point.
        warped: ``(B, N, 2)`` src mapped by ``tps``.
    """

    indices: torch.Tensor
    tps: TPS
    cost: torch.Tensor
    inlier_fraction: torch.Tensor
    warped: torch.Tensor


def _positive(name: str, v, allow_zero: bool = False) -> float:
    ok = (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
          and (v >= 0 if allow_zero else v > 0))
    if not ok:
        raise InputError(f"{name}: expected a finite number {'>=' if allow_zero else '>'} 0, got {v!r}")
    return float(v)


def match_shapes(src, dst, *, n_radial: int = 5, n_angular: int = 12, r_inner: float = 0.125,
                 r_outer: float = 2.0, rotation_invariant: bool = False, method: str = "hungarian",
                 outlier_cost: float = 0.25, locality: float = 0.1, sinkhorn_epsilon: float = 0.02,
                 sinkhorn_iterations: int = 100,
                 regularization: Union[float, Sequence[float]] = (1.0, 0.1, 0.01), backend: str = "auto") -> ShapeMatch:
    """Match two batches of shapes point to point and fit the thin-plate spline between them.

    One round per entry of ``regularization`` (annealed, e.g. 1, 0.1, 0.01): shape contexts of the
    currently warped src against those of dst (computed once), cost
    ``chi2 + locality * |warped_i - dst_j| / mean pairwise distance of dst``, assignment with
    dummies at ``outlier_cost`` (``method='hungarian'``: exact; ``'sinkhorn'``: entropic, the TPS
    then fits the plan's soft targets weighted by each point's inlier mass), a TPS fit from src to
    the matched dst points with the round's regulariser (outliers get weight 0), and the warp of
    src. Where a shape has fewer than 3 inliers its previous warp is kept, with a
    :class:`RetargetWarning`. All B pairs are processed together (one descriptor, cost and TPS
    call per round; only the Hungarian solver loops over the batch).

    Convention: pixels, x right, y down; contours counter-clockwise on screen when
    ``rotation_invariant`` (tangents come from the point order).

    Args:
        src: ``(B, N, 2)`` points of the first shapes (e.g. contours of frames 0..F-2).
        dst: ``(B, M, 2)`` points of the second shapes (e.g. frames 1..F-1).
        n_radial, n_angular, r_inner, r_outer, rotation_invariant: shape context parameters, see
            :func:`~torchretarget.match.shape_context.shape_context`.
        method: ``"hungarian"`` or ``"sinkhorn"``.
        outlier_cost: cost of matching a point to a dummy (chi-square costs lie in [0, 1]).
        locality: weight of the normalised distance term; 0 uses descriptors alone.
        sinkhorn_epsilon, sinkhorn_iterations: Sinkhorn settings (``method='sinkhorn'``).
        regularization: TPS regulariser of each round, in units of the mean squared pairwise
            distance of src; its length is the number of rounds.
        backend: ``"numba"``: the compiled CPU path (:mod:`~torchretarget.match.kernels`, one pair per
            call, the pairs over a thread pool), which needs ``method="hungarian"``, CPU tensors and no
            gradients; ``"torch"``: torch ops (any device, differentiable up to the assignment);
            ``"auto"``: numba where it applies and is importable, else torch. Both give the same
            matches (tests/match/test_kernels.py).

    Returns:
        :class:`ShapeMatch`.
    """
    src = as_tensor(src, "src")
    if not src.is_floating_point():
        src = src.to(torch.get_default_dtype())
    dst = as_tensor(dst, "dst", dtype=src.dtype)
    b = check_shape(src, "src", ("B", "N", 2))
    check_shape(dst, "dst", (b["B"], "M", 2))
    if backend not in ("auto", "torch", "numba"):
        raise InputError(f"backend: expected 'auto', 'torch' or 'numba', got {backend!r}")
    applies = (method == "hungarian" and src.device.type == "cpu" and dst.device.type == "cpu"
               and not (src.requires_grad or dst.requires_grad))
    if backend == "numba" and not applies:
        raise InputError(f"backend='numba': the compiled path runs method='hungarian' on CPU tensors without "
                         f"gradients; got method={method!r}, device {src.device.type}, "
                         f"requires_grad={src.requires_grad or dst.requires_grad}")
    compiled = applies and backend != "torch"
    if not compiled:  # the compiled path checks its numpy copies (cheaper than torch's reductions)
        check_finite(src, "src")
        check_finite(dst, "dst")
    B, N, _ = src.shape
    M = dst.shape[1]
    if N < 3 or M < 3:
        raise InputError(f"src, dst: expected at least 3 points per shape, got N={N}, M={M}")
    if method not in ("hungarian", "sinkhorn"):
        raise InputError(f"method: expected 'hungarian' or 'sinkhorn', got {method!r}")
    outlier_cost = _positive("outlier_cost", outlier_cost)
    locality = _positive("locality", locality, allow_zero=True)
    if isinstance(regularization, (int, float)) and not isinstance(regularization, bool):
        regularization = (regularization,)
    try:
        regs = [float(r) for r in regularization]
    except (TypeError, ValueError):
        raise InputError(f"regularization: expected a number or a sequence of numbers, "
                         f"got {regularization!r}") from None
    if not regs:
        raise InputError("regularization: expected at least one round, got an empty sequence")
    for i, r in enumerate(regs):
        _positive(f"regularization[{i}]", r, allow_zero=True)
    if method == "sinkhorn":
        sinkhorn_epsilon = _positive("sinkhorn_epsilon", sinkhorn_epsilon)
        if isinstance(sinkhorn_iterations, bool) or not isinstance(sinkhorn_iterations, int) or sinkhorn_iterations < 1:
            raise InputError(f"sinkhorn_iterations: expected an integer >= 1, got {sinkhorn_iterations!r}")
    sc_args = dict(n_radial=n_radial, n_angular=n_angular, r_inner=r_inner, r_outer=r_outer,
                   rotation_invariant=rotation_invariant)
    if compiled:
        from . import kernels  # numba loads here, not with the package

        if kernels.available():
            _check_bins(n_radial, n_angular, r_inner, r_outer)
            return _match_compiled(src, dst, sc_args, outlier_cost, locality, regs)
        if backend == "numba":
            raise InputError("backend='numba': numba is not importable here (pip install numba), use 'auto' or 'torch'")
        check_finite(src, "src")
        check_finite(dst, "dst")
    # A few pairs make many small ops (150 x 150) where intra-op threads cost more than they save
    # (measured: one pair at 150 points, 2 cores: ~1.3x faster on one thread); large batches keep
    # torch's threads (and share per-pair solvers over a small thread pool). torch's thread count
    # is process-wide: it is restored on return.
    with torch_threads(1 if B * N * M <= _SINGLE_THREAD_MAX else None):
        return _match(src, dst, B, N, M, sc_args, method, outlier_cost, locality, sinkhorn_epsilon,
                      sinkhorn_iterations, regs)


_SINGLE_THREAD_MAX = 4 * 150 * 150  # B * N * M up to which match_shapes runs on one thread


def _match_compiled(src, dst, sc_args, outlier_cost, locality, regs) -> ShapeMatch:
    """:func:`match_shapes` with ``method='hungarian'`` by :func:`kernels.match_pair`, pair by pair."""
    import numpy as np

    from . import kernels

    B, N, _ = src.shape
    # numpy conversions: a few microseconds each where torch's cost ten (this wrapper was a tenth
    # of one pair's time).
    plain = src.dtype in (torch.float32, torch.float64)  # else (half precisions) through torch
    a = np.ascontiguousarray((src.detach() if plain else src.detach().double()).numpy(), dtype=np.float64)
    b = np.ascontiguousarray((dst.detach() if plain else dst.detach().double()).numpy(), dtype=np.float64)
    for t, x, name in ((src, a, "src"), (dst, b, "dst")):
        if not np.isfinite(x).all():
            check_finite(t, name)  # raises, naming the first bad value
    indices = np.empty((B, N), dtype=np.int64)
    warped = np.empty((B, N, 2))
    kernel = np.empty((B, N, 2))
    affine = np.empty((B, 3, 2))
    chi = np.empty((B, N))
    status = np.zeros(B, dtype=np.int64)
    args = (sc_args["n_radial"], sc_args["n_angular"], float(sc_args["r_inner"]), float(sc_args["r_outer"]),
            bool(sc_args["rotation_invariant"]), outlier_cost, locality, np.asarray(regs, dtype=np.float64))

    def run(b0: int, b1: int) -> None:
        for i in range(b0, b1):
            status[i] = kernels.match_pair(a[i], b[i], *args, indices[i], warped[i], kernel[i], affine[i], chi[i])

    workers = min(B, torch.get_num_threads(), 4)
    try:
        if workers > 1:  # the kernel releases the GIL
            bounds = np.linspace(0, B, workers + 1).astype(int)
            list(shared_pool().map(lambda k: run(bounds[k], bounds[k + 1]), range(workers)))
        else:
            run(0, B)
    except np.linalg.LinAlgError as exc:
        raise ConvergenceError(f"match_shapes: singular thin-plate spline system (are the matched src points "
                               f"collinear or repeated?): {exc}") from None
    if status.any():
        if (status == 1).any():
            raise ConvergenceError(f"match_shapes: the thin-plate spline of batch elements "
                                   f"{np.flatnonzero(status == 1).tolist()} gave non-finite coefficients "
                                   f"(are the matched src points collinear or repeated?)")
        warn(f"match_shapes: batch elements {np.flatnonzero(status < 0).tolist()} have fewer than 3 "
             f"inlier matches in some round; their previous warp is kept")
    n_in = (indices >= 0).sum(1)
    mean_cost = np.where(n_in > 0, chi.sum(1) / np.maximum(n_in, 1), 1.0)
    def out(x):
        if plain:
            return torch.from_numpy(x.astype(np.float32 if src.dtype == torch.float32 else np.float64, copy=False))
        return torch.from_numpy(x).to(src.dtype)

    return ShapeMatch(indices=torch.from_numpy(indices), tps=TPS(control=src, kernel=out(kernel), affine=out(affine)),
                      cost=out(mean_cost), inlier_fraction=out(n_in / N), warped=out(warped))


def _match(src, dst, B, N, M, sc_args, method, outlier_cost, locality, sinkhorn_epsilon, sinkhorn_iterations,
           regs) -> ShapeMatch:
    # Precomputed once: dst descriptors and scale.
    h_dst = shape_context(dst, **sc_args)  # also checks the shape context arguments
    sparse_chi2 = src.device.type == "cpu"
    if sparse_chi2:  # see _chi2_counts
        inv_h_dst_t = 1.0 / h_dst.transpose(1, 2).contiguous()  # inf where a bin is empty
        top = 0.5 * (1.0 + h_dst.sum(-1))[:, None, :]
    dst_scale = _mean_pairwise_distance(torch.cdist(dst, dst)).clamp_min(1e-12)
    loc_scale = (locality / dst_scale)[:, None, None]
    pre = tps_precompute(src)  # the TPS system's src part, shared by all rounds (float64 inside, see fit_tps)
    wide = pre.L.dtype
    dst_w = dst.to(wide)
    warped = src
    ones = torch.ones(B, N, dtype=wide, device=src.device)
    for r in regs:
        counts = _sc_counts(warped, **sc_args)
        chi = _chi2_counts(counts, inv_h_dst_t, top) if sparse_chi2 else _chi2(_normalise(counts, src.dtype), h_dst)
        cost = torch.cdist(warped, dst).mul_(loc_scale).add_(chi) if locality > 0 else chi
        if method == "hungarian":
            idx = _hungarian(cost, outlier_cost)
            inlier = idx >= 0
            targets = torch.gather(dst_w, 1, idx.clamp_min(0)[..., None].expand(B, N, 2))
            weights = inlier.to(wide)
        else:
            res = _sinkhorn(cost, outlier_cost, sinkhorn_epsilon, sinkhorn_iterations)
            idx = res.indices
            inlier = idx >= 0
            real = res.plan[:, :N, :M].to(wide)
            mass = real.sum(2)
            targets = (real @ dst_w) / mass.clamp_min(1e-12)[..., None]
            weights = torch.where(inlier, mass.clamp(0.0, 1.0), torch.zeros_like(mass))
        few = inlier.sum(1) < 3
        if bool(few.any()):
            warn(f"match_shapes: batch elements {torch.nonzero(few).flatten().tolist()} have fewer than 3 "
                 f"inlier matches; their previous warp is kept")
            targets = torch.where(few[:, None, None], warped.to(wide), targets)
            weights = torch.where(few[:, None], ones, weights)
        sol = tps_solve(pre, targets, r, weights)
        warped = sol.warp_controls()

    n_in = inlier.sum(1)
    matched_chi = torch.gather(chi, 2, idx.clamp_min(0)[..., None]).squeeze(2)
    mean_cost = torch.where(n_in > 0, (matched_chi * inlier).sum(1) / n_in.clamp_min(1), torch.ones_like(n_in,
                            dtype=src.dtype))
    return ShapeMatch(indices=idx, tps=sol.spline(), cost=mean_cost, inlier_fraction=n_in.to(src.dtype) / N,
                      warped=warped)
