"""Point assignment with outliers: exact (Hungarian) and entropic (Sinkhorn, differentiable).

Both solve the same problem: every point of either set is matched to one point of the other set,
or to a dummy at ``outlier_cost``. An unmatched pair of points therefore costs ``2 * outlier_cost``,
so a pair ``(i, j)`` is only ever matched when ``cost[i, j] < 2 * outlier_cost``.
"""
from __future__ import annotations

import math
from typing import NamedTuple, Optional

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from ..core.checks import as_tensor, check_shape
from ..core.errors import InputError
from ..core.threads import MAX_WORKERS, shared_pool

__all__ = ["hungarian_match", "sinkhorn_match", "SinkhornResult"]


def _check_cost(cost, outlier_cost) -> torch.Tensor:
    cost = as_tensor(cost, "cost")
    if not cost.is_floating_point():
        cost = cost.to(torch.get_default_dtype())
    check_shape(cost, "cost", ("B", "N", "M"))
    if bool(torch.isnan(cost).any()) or bool((cost == -math.inf).any()):
        raise InputError("cost: expected finite values or +inf, got NaN or -inf")
    if isinstance(outlier_cost, bool) or not isinstance(outlier_cost, (int, float)) or not (
            0 < outlier_cost < math.inf):
        raise InputError(f"outlier_cost: expected a finite number > 0, got {outlier_cost!r}")
    return cost


def hungarian_match(cost, outlier_cost: float) -> torch.Tensor:
    """Optimal one-to-one assignment with dummies, by scipy's ``linear_sum_assignment``.

    Minimises ``sum of matched cost[i, j] + outlier_cost * (unmatched rows + unmatched columns)``,
    the problem of the augmented square matrix ``[[cost, D_N], [D_M, 0]]`` whose dummy blocks hold
    ``outlier_cost`` (Belongie et al.). It is solved exactly on the ``N x M`` matrix
    ``min(cost, 2 * outlier_cost)`` instead, a quarter of the size: a full matching of that
    matrix, with its pairs at ``>= 2 * outlier_cost`` declared outliers, has the same optimum.

    Args:
        cost: ``(B, N, M)`` matching costs (``+inf`` forbids a pair).
        outlier_cost: cost of matching a point to a dummy, > 0.

    Returns:
        ``(B, N)`` int64: the column matched to each row, or -1 for a dummy.

    Example:
        >>> hungarian_match(torch.tensor([[[0.0, 1.0], [1.0, 0.9]]]), 0.25)
        tensor([[ 0, -1]])
    """
    cost = _check_cost(cost, outlier_cost)
    return _hungarian(cost, float(outlier_cost))


def _hungarian(cost: torch.Tensor, outlier_cost: float) -> torch.Tensor:
    B, N, M = cost.shape
    if N == 0 or M == 0:
        return torch.full((B, N), -1, dtype=torch.int64, device=cost.device)
    clipped = np.minimum(cost.detach().cpu().to(torch.float64).numpy(), 2.0 * outlier_cost)  # one float64 copy
    threshold = 2.0 * outlier_cost
    result = np.full((B, N), -1, dtype=np.int64)

    def solve(b0: int, b1: int) -> None:
        for b in range(b0, b1):
            rows, cols = linear_sum_assignment(clipped[b])
            keep = clipped[b, rows, cols] < threshold
            result[b, rows[keep]] = cols[keep]

    workers = min(B, torch.get_num_threads(), MAX_WORKERS)
    if workers > 1:
        # scipy's solver releases the GIL: split the batch over a few threads.
        bounds = np.linspace(0, B, workers + 1).astype(int)
        list(shared_pool().map(lambda k: solve(bounds[k], bounds[k + 1]), range(workers)))
    else:
        solve(0, B)
    return torch.from_numpy(result).to(cost.device)


class SinkhornResult(NamedTuple):
    """Entropic transport plan with dustbins.

    Attributes:
        plan: ``(B, N+1, M+1)`` transport plan; row i < N and column j < M carry mass 1 each, the
            dustbin row (index N) carries M and the dustbin column (index M) carries N. ``plan[b, i, j]``
            is the probability-like weight that point i matches point j (or a dummy, j = M).
        indices: ``(B, N)`` int64 argmax of each real row over the M+1 columns; -1 where it is the
            dustbin.
    """

    plan: torch.Tensor
    indices: torch.Tensor


def sinkhorn_match(cost, outlier_cost: float, epsilon: float = 0.02, iterations: int = 100) -> SinkhornResult:
    """Entropy-regularised assignment with a dustbin row and column, differentiable.

    Solves ``min <P, C> - epsilon * H(P)`` over plans of the augmented cost
    ``C = [[cost, outlier_cost], [outlier_cost, 0]]`` (the dustbins are the dummies of
    :func:`hungarian_match`, so as ``epsilon -> 0`` the plan tends to the Hungarian assignment)
    with row marginals ``[1]*N + [M]`` and column marginals ``[1]*M + [N]``, by ``iterations``
    Sinkhorn sweeps (rows then columns; column marginals are exact after the last sweep, rows
    converge), in float64. The sweeps use the scaling form (two batched mat-vecs) when the kernel
    ``exp(-C / epsilon)`` spans less than ``exp(300)`` (defaults: costs in [0, 1.5] over 0.02
    span exp(75)) and the log domain (log-sum-exp) otherwise, so small ``epsilon`` cannot
    underflow. Differentiable with respect to ``cost`` by autograd through the sweeps;
    memory for the backward pass grows as ``iterations * B * N * M``.

    Args:
        cost: ``(B, N, M)`` matching costs, finite.
        outlier_cost: cost of matching a point to a dustbin, > 0.
        epsilon: entropic regularisation (in cost units), > 0.
        iterations: Sinkhorn sweeps, >= 1.

    Returns:
        :class:`SinkhornResult` with ``plan (B, N+1, M+1)`` and ``indices (B, N)``.
    """
    cost = _check_cost(cost, outlier_cost)
    if not bool(torch.isfinite(cost).all()):
        raise InputError("cost: expected finite values for sinkhorn_match, got +inf")
    if isinstance(epsilon, bool) or not isinstance(epsilon, (int, float)) or not (0 < epsilon < math.inf):
        raise InputError(f"epsilon: expected a finite number > 0, got {epsilon!r}")
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
        raise InputError(f"iterations: expected an integer >= 1, got {iterations!r}")
    if cost.shape[1] == 0 or cost.shape[2] == 0:
        raise InputError(f"cost: expected at least one row and one column, got shape {tuple(cost.shape)}")
    return _sinkhorn(cost, float(outlier_cost), float(epsilon), iterations)


def _sinkhorn(cost: torch.Tensor, outlier_cost: float, epsilon: float, iterations: int,
              log_domain: Optional[bool] = None) -> SinkhornResult:
    B, N, M = cost.shape
    out_dtype = cost.dtype
    dt = torch.float64  # the scalings span many orders of magnitude: float64 whatever the input
    aug = torch.cat([cost.to(dt), torch.full((B, N, 1), outlier_cost, dtype=dt, device=cost.device)], dim=2)
    last = torch.full((B, 1, M + 1), outlier_cost, dtype=dt, device=cost.device)
    last[:, :, M] = 0.0
    aug = torch.cat([aug, last], dim=1)
    z = aug / (-epsilon)
    a = torch.ones(N + 1, dtype=dt, device=cost.device)
    a[N] = M
    b = torch.ones(M + 1, dtype=dt, device=cost.device)
    b[M] = N
    z_max = z.detach().amax(dim=(1, 2), keepdim=True)
    spread = float((z_max - z.detach().amin(dim=(1, 2), keepdim=True)).max())
    if log_domain is None:
        # exp(z - z_max) >= exp(-300) keeps the kernel and the scalings well inside float64.
        log_domain = spread > 300.0
    if not log_domain:
        # Scaling form: u = a / (K v), v = b / (K^T u), two batched mat-vecs per sweep.
        K = torch.exp(z - z_max)
        v = torch.ones(B, M + 1, 1, dtype=dt, device=cost.device)
        Kt = K.transpose(1, 2).contiguous()  # contiguous: a faster batched mat-vec
        for _ in range(iterations):
            u = a[:, None] / (K @ v)
            v = b[:, None] / (Kt @ u)
        plan = u * K * v.transpose(1, 2)
    else:
        log_a, log_b = torch.log(a), torch.log(b)
        log_v = torch.zeros(B, M + 1, dtype=dt, device=cost.device)
        for _ in range(iterations):
            log_u = log_a - torch.logsumexp(z + log_v[:, None, :], dim=2)
            log_v = log_b - torch.logsumexp(z + log_u[:, :, None], dim=1)
        plan = torch.exp(z + log_u[:, :, None] + log_v[:, None, :])
    plan = plan.to(out_dtype)
    idx = plan[:, :N, :].detach().argmax(dim=2)
    idx = torch.where(idx == M, torch.full_like(idx, -1), idx)
    return SinkhornResult(plan=plan, indices=idx)
