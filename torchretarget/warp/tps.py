"""Regularised, weighted thin-plate splines in 2D, batched (Bookstein 1989; Belongie et al. 2002).

``f(x) = a_0 + x @ A + sum_i w_i U(|x - c_i|)`` with ``U(r) = r^2 log r^2``, kernels centred on the
control points ``c_i`` (the source points of the fit). Same layout as kornia's
``get_tps_transform`` / ``warp_points_tps`` (kernel ``(B, N, 2)``, affine ``(B, 3, 2)`` with the
translation in row 0), so the two interoperate; kornia's kernel is ``r^2 log r``, half of ours, so
its kernel weights are twice these for the same spline.
"""
from __future__ import annotations

import math
from typing import NamedTuple, Optional

import torch

from ..core.checks import as_tensor, check_finite, check_shape
from ..core.errors import ConvergenceError, InputError

__all__ = ["TPS", "fit_tps", "tps_transform", "bending_energy", "tps_kernel"]


class TPS(NamedTuple):
    """A batch of 2D thin-plate splines.

    Attributes:
        control: ``(B, N, 2)`` kernel centres (the source points of the fit).
        kernel: ``(B, N, 2)`` kernel weights ``w``; columns are the x and y outputs.
        affine: ``(B, 3, 2)`` affine part: row 0 the translation, rows 1-2 the linear map applied
            as ``x @ affine[1:]``.
    """

    control: torch.Tensor
    kernel: torch.Tensor
    affine: torch.Tensor


def tps_kernel(d2: torch.Tensor) -> torch.Tensor:
    """``U = r^2 log r^2`` of squared distances ``d2``, 0 at 0 (gradient-safe there)."""
    safe = torch.where(d2 > 0, d2, torch.ones_like(d2))
    return d2 * torch.log(safe)


def _sqdist(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    # Explicit differences: exact zeros on the diagonal, unlike the |x|^2 - 2xy + |y|^2 expansion.
    dx = x[:, :, None, 0] - y[:, None, :, 0]
    dy = x[:, :, None, 1] - y[:, None, :, 1]
    return dx * dx + dy * dy


def _check_pts(t, name: str) -> torch.Tensor:
    t = as_tensor(t, name)
    if not t.is_floating_point():
        t = t.to(torch.get_default_dtype())
    check_shape(t, name, ("B", "N", 2))
    check_finite(t, name)
    return t


def fit_tps(src, dst, regularization: float = 0.0, weights=None) -> TPS:
    """Fit the thin-plate spline that maps ``src`` onto ``dst`` (smoothly, when regularised).

    Minimises ``sum_i w_i |dst_i - f(src_i)|^2 + lambda * I_f`` (``I_f`` the bending energy), i.e.
    solves ``[[K + lambda W^-1, P], [P^T, 0]] [kernel; affine] = [dst; 0]``. ``lambda`` is
    ``regularization`` times the mean squared pairwise distance of ``src``, so the same value means
    the same smoothness at any scale (Belongie et al. scale by alpha^2 likewise). With
    ``regularization=0`` the spline interpolates every point of non-zero weight exactly. The
    system is solved in coordinates centred and scaled to the spread of ``src`` (for conditioning),
    in float64 whatever the input dtype, and the coefficients mapped back and returned in the input
    dtype; one ``torch.linalg.solve`` call serves all B fits (CPU batches of large systems go one
    matrix at a time, working around an MKL threading bug) and is differentiable. An unregularised
    fit of noisy points has large coefficients whose float32 rounding alone can move the map by
    ~0.02 px: keep ``regularization > 0`` (or use float64) for such data.

    Weights: ``weights[b, i] = 0`` removes point i from the fit (its row becomes ``kernel_i = 0``),
    so outliers or dummy matches can be passed without compacting the arrays; a weight in (0, 1]
    is a confidence that scales point i's own regulariser to ``lambda / w_i`` (it changes nothing
    when ``regularization == 0``).

    Convention: any 2D frame, e.g. pixels with x right, y down; ``src`` and ``dst`` in the same units.

    Args:
        src: ``(B, N, 2)`` source points (the kernel centres).
        dst: ``(B, N, 2)`` their targets.
        regularization: bending penalty in units of the mean squared pairwise distance, >= 0.
        weights: ``(B, N)`` non-negative per-point weights, or None for all ones. Each shape needs at
            least 3 points of non-zero weight, not all collinear.

    Returns:
        :class:`TPS` with ``control = src``.

    Raises:
        InputError: bad shapes, values, or fewer than 3 weighted points.
        ConvergenceError: the system is singular (e.g. all weighted points collinear).

    Example:
        >>> src = torch.rand(1, 10, 2)
        >>> tps = fit_tps(src, src * 2 + 1)
        >>> torch.allclose(tps_transform(tps, src), src * 2 + 1, atol=1e-4)
        True
    """
    src = _check_pts(src, "src")
    dst = as_tensor(dst, "dst", dtype=src.dtype)
    check_shape(dst, "dst", tuple(src.shape))
    check_finite(dst, "dst")
    if isinstance(regularization, bool) or not isinstance(regularization, (int, float)) or not (
            0 <= regularization < math.inf):
        raise InputError(f"regularization: expected a finite number >= 0, got {regularization!r}")
    B, N, _ = src.shape
    if weights is not None:
        weights = as_tensor(weights, "weights", dtype=src.dtype)
        check_shape(weights, "weights", (B, N))
        check_finite(weights, "weights")
        if bool((weights < 0).any()):
            raise InputError("weights: expected values >= 0, got negative weights")
        active = weights > 0
        n_active = active.sum(1)
        if bool((n_active < 3).any()):
            b = int(torch.nonzero(n_active < 3)[0])
            raise InputError(f"weights: expected at least 3 points of non-zero weight per shape, "
                             f"got {int(n_active[b])} in batch element {b}")
    elif N < 3:
        raise InputError(f"src: expected at least 3 points per shape, got {N}")

    wide = _wide(src.dtype)
    pre = _precompute(src.to(wide))
    tps = _solve(pre, dst.to(wide), float(regularization), None if weights is None else weights.to(wide))
    return TPS(control=src, kernel=tps.kernel.to(src.dtype), affine=tps.affine.to(src.dtype))


def _wide(dtype: torch.dtype) -> torch.dtype:
    # The r^2 log r^2 basis cancels large terms against the affine part: float32 loses pixels on
    # a 150-point fit, so the solve and the evaluation run in float64.
    return torch.float64 if dtype in (torch.float16, torch.bfloat16, torch.float32) else dtype


class _Pre(NamedTuple):
    """What a TPS fit needs from src alone; reused across rounds that change only targets and weights."""

    src: torch.Tensor  # (B, N, 2)
    K: torch.Tensor  # (B, N, N) kernel matrix of src in normalised units
    K_orig: torch.Tensor  # (B, N, N) kernel matrix in original units (evaluates the spline at src)
    P: torch.Tensor  # (B, N, 3) [1, x', y']
    p2: torch.Tensor  # (B, N, 1) |x'|^2
    centre: torch.Tensor  # (B, 1, 2)
    s: torch.Tensor  # (B,) scale


def _precompute(src: torch.Tensor) -> _Pre:
    B, N, _ = src.shape
    # Normalise for conditioning: x' = (x - c) / s, s^2 the mean squared pairwise distance.
    centre = src.mean(1, keepdim=True)
    d2 = _sqdist(src, src)
    mean_d2 = d2.sum((1, 2)) / (N * (N - 1))
    s = torch.sqrt(mean_d2).clamp_min(torch.finfo(src.dtype).tiny ** 0.25)
    p = (src - centre) / s[:, None, None]
    K_orig = tps_kernel(d2)
    s2 = (s * s)[:, None, None]
    # U(d2 / s^2) = U(d2) / s^2 - log(s^2) d2 / s^2
    K = K_orig / s2 - torch.log(s2) * d2 / s2
    P = torch.cat([torch.ones(B, N, 1, dtype=src.dtype), p], dim=2)
    return _Pre(src, K, K_orig, P, (p * p).sum(-1, keepdim=True), centre, s)


def _solve(pre: _Pre, dst: torch.Tensor, regularization: float, weights: Optional[torch.Tensor]) -> TPS:
    B, N, _ = pre.src.shape
    dt = pre.src.dtype
    K, P = pre.K, pre.P
    # lambda = regularization * mean_d2 in original units; in normalised units (mean_d2' = 1, and the
    # bending energy scales by 1/s^2) the same smoothness is lambda' = regularization itself.
    active = None if weights is None else weights > 0
    if regularization > 0:
        if weights is None:
            K = K + regularization * torch.eye(N, dtype=dt)
        else:
            diag = regularization / torch.where(active, weights, torch.ones_like(weights))
            K = K + torch.diag_embed(diag)
    rhs_top = dst
    P_rows = P
    if active is not None:
        # Inactive rows: kernel_i = 0, right-hand side 0.
        K = torch.where(active[:, :, None], K, torch.eye(N, dtype=dt))
        P_rows = P * active[..., None]
        rhs_top = dst * active[..., None]
    L = torch.cat([torch.cat([K, P_rows], dim=2),
                   torch.cat([P.transpose(1, 2), torch.zeros(B, 3, 3, dtype=dt)], dim=2)], dim=1)
    rhs = torch.cat([rhs_top, torch.zeros(B, 3, 2, dtype=dt)], dim=1)
    try:
        sol = _batched_solve(L, rhs)
    except RuntimeError as exc:  # torch.linalg.LinAlgError subclasses RuntimeError
        raise ConvergenceError(f"fit_tps: singular thin-plate spline system (are the weighted src points "
                               f"collinear or repeated?): {exc}") from None
    if not bool(torch.isfinite(sol).all()):
        raise ConvergenceError("fit_tps: the thin-plate spline system gave non-finite coefficients "
                               "(are the weighted src points collinear or repeated?)")
    w, a = sol[:, :N], sol[:, N:]  # f(x) = a0 + x' @ A' + sum w U(|x' - p'|)
    if active is not None:
        w = w * active[..., None]  # exactly 0 for ignored points, not solver round-off
    # Back to original units: U(|x'-p'|) = U(|x-p|)/s^2 - log(s^2) |x'-p'|^2, and
    # sum_i w_i |x'-p'_i|^2 = sum_i w_i |p'_i|^2 by the constraints sum w = 0, sum w p' = 0.
    s2 = (pre.s * pre.s)[:, None, None]
    kernel = w / s2
    lin = a[:, 1:] / pre.s[:, None, None]
    const = a[:, :1] - torch.log(s2) * (w * pre.p2).sum(1, keepdim=True)
    trans = const - pre.centre @ lin
    return TPS(control=pre.src, kernel=kernel, affine=torch.cat([trans, lin], dim=1))


def _batched_solve(A: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``torch.linalg.solve`` over a batch, one matrix at a time where batching is unsafe.

    With torch 2.13's CPU build (MKL), a batched solve of B >= 2 systems of size >= ~150 with more
    than one intra-op thread fails ("oneMKL ERROR: Parameter 6 was incorrect on entry to DLASWP")
    or hangs; single systems are fine, and as fast here (the LU is the work, not the loop).
    """
    B, n = A.shape[0], A.shape[-1]
    if B == 1 or n < 100 or A.device.type != "cpu" or torch.get_num_threads() == 1:
        return torch.linalg.solve(A, b)
    return torch.stack([torch.linalg.solve(A[i], b[i]) for i in range(B)])


def _warp_controls(pre: _Pre, tps: TPS) -> torch.Tensor:
    """The spline evaluated at its own control points, reusing the precomputed kernel matrix."""
    return tps.affine[:, :1] + pre.src @ tps.affine[:, 1:] + pre.K_orig @ tps.kernel


def _check_tps(tps) -> TPS:
    if not isinstance(tps, tuple) or len(tps) != 3:
        raise InputError(f"tps: expected a TPS (control, kernel, affine), got {type(tps).__name__}")
    control, kernel, affine = (as_tensor(t, n) for t, n in zip(tps, ("tps.control", "tps.kernel", "tps.affine")))
    b = check_shape(control, "tps.control", ("B", "N", 2))
    check_shape(kernel, "tps.kernel", (b["B"], b["N"], 2))
    check_shape(affine, "tps.affine", (b["B"], 3, 2))
    return TPS(control, kernel, affine)


def tps_transform(tps: TPS, points) -> torch.Tensor:
    """Apply thin-plate splines to points.

    Convention: the frame the spline was fitted in (e.g. pixels, x right, y down).

    Args:
        tps: a :class:`TPS` batch of B splines.
        points: ``(B, M, 2)`` points to map (M may differ from the number of control points).

    Returns:
        ``(B, M, 2)`` mapped points.
    """
    tps = _check_tps(tps)
    points = as_tensor(points, "points", dtype=tps.control.dtype)
    check_shape(points, "points", (tps.control.shape[0], "M", 2))
    check_finite(points, "points")
    wide = _wide(points.dtype)
    control, kernel, affine = (t.to(wide) for t in tps)
    x = points.to(wide)
    U = tps_kernel(_sqdist(x, control))
    return (affine[:, :1] + x @ affine[:, 1:] + U @ kernel).to(points.dtype)


def bending_energy(tps: TPS) -> torch.Tensor:
    """Bookstein's bending energy ``sum_d w_d^T K w_d`` of each spline (0 for an affine map).

    Proportional to the integral of ``f_xx^2 + 2 f_xy^2 + f_yy^2`` summed over both outputs; it has
    units of (output units)^2, like the map itself, and is what the regulariser penalises.

    Args:
        tps: a :class:`TPS` batch of B splines.

    Returns:
        ``(B,)`` energies, >= 0 up to round-off.
    """
    tps = _check_tps(tps)
    wide = _wide(tps.control.dtype)
    control, kernel = tps.control.to(wide), tps.kernel.to(wide)
    K = tps_kernel(_sqdist(control, control))
    return (kernel * (K @ kernel)).sum((1, 2)).to(tps.control.dtype)
