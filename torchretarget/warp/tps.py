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

from ..core.checks import as_tensor, check_finite, check_shape, has_values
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
    dtype. Differentiable inputs go through ``torch.linalg.solve`` (CPU batches of large systems one
    matrix at a time, working around an MKL threading bug); without gradients, CPU systems of
    100+ points are solved by LAPACK's ``dgesv`` (scipy) over a few threads (same results). An
    unregularised fit of noisy points has large coefficients whose float32 rounding alone can move
    the map by ~0.02 px: keep ``regularization > 0`` (or use float64) for such data.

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
    return tps_solve(tps_precompute(src), dst, regularization, weights).spline()


class TPSPrecomputation(NamedTuple):
    """What a TPS fit needs from src alone (:func:`tps_precompute`), reused by every :func:`tps_solve`
    that changes only targets, weights or the regulariser (e.g. the rounds of shape matching)."""

    src: torch.Tensor  # (B, N, 2) in the solve's dtype (float64 for float32 input)
    K: torch.Tensor  # (B, N, N) kernel matrix of src in normalised units (a view into L)
    P: torch.Tensor  # (B, N, 3) [1, x', y']
    p2: torch.Tensor  # (B, N, 1) |x'|^2
    centre: torch.Tensor  # (B, 1, 2)
    s: torch.Tensor  # (B,) scale
    L: torch.Tensor  # (B, N+3, N+3) the unregularised, unweighted system [[K, P], [P^T, 0]]
    dtype: Optional[torch.dtype] = None  # src's dtype as given: the spline's


class TPSSolution(NamedTuple):
    """The coefficients :func:`tps_solve` found, in the precomputation's normalised units."""

    pre: TPSPrecomputation
    coefficients: torch.Tensor  # (B, N + 3, 2) [w; a], w exactly 0 for weight-0 points

    def spline(self) -> TPS:
        """The :class:`TPS` in original units and src's dtype."""
        tps = _to_tps(self.pre, self.coefficients)
        dt = self.pre.dtype or self.pre.src.dtype
        return TPS(control=tps.control.to(dt), kernel=tps.kernel.to(dt), affine=tps.affine.to(dt))

    def warp_controls(self) -> torch.Tensor:
        """``(B, N, 2)`` the spline at its own control points (src), in src's dtype, without rebuilding kernels."""
        N = self.pre.src.shape[1]
        sol = self.coefficients
        out = torch.baddbmm(self.pre.P @ sol[:, N:], self.pre.K, sol[:, :N])
        return out.to(self.pre.dtype or self.pre.src.dtype)


def tps_precompute(src) -> TPSPrecomputation:
    """Precompute the TPS system of control points ``src (B, N, 2)`` once, for many :func:`tps_solve`
    (in float64 whatever src's dtype; see :func:`fit_tps`)."""
    src = _check_pts(src, "src")
    if src.shape[1] < 3:
        raise InputError(f"src: expected at least 3 points per shape, got {src.shape[1]}")
    return _precompute(src.to(_wide(src.dtype)))._replace(dtype=src.dtype)


def tps_solve(pre: TPSPrecomputation, dst, regularization: float = 0.0, weights=None) -> TPSSolution:
    """Solve the precomputed TPS system for targets ``dst (B, N, 2)``: see :func:`fit_tps` for the energy,
    ``regularization`` and ``weights``. ``.spline()`` of the result is the :class:`TPS`,
    ``.warp_controls()`` the warped control points.

    Raises:
        InputError: bad shapes, values, or fewer than 3 weighted points.
        ConvergenceError: the system is singular (e.g. all weighted points collinear).
    """
    B, N, _ = pre.src.shape
    wide = pre.L.dtype
    dst = as_tensor(dst, "dst", dtype=wide)
    check_shape(dst, "dst", (B, N, 2))
    check_finite(dst, "dst")
    if isinstance(regularization, bool) or not isinstance(regularization, (int, float)) or not (
            0 <= regularization < math.inf):
        raise InputError(f"regularization: expected a finite number >= 0, got {regularization!r}")
    if weights is not None:
        weights = as_tensor(weights, "weights", dtype=wide)
        check_shape(weights, "weights", (B, N))
        check_finite(weights, "weights")
        if bool((weights < 0).any()):
            raise InputError("weights: expected values >= 0, got negative weights")
        n_active = (weights > 0).sum(1)
        if bool((n_active < 3).any()):
            b = int(torch.nonzero(n_active < 3)[0])
            raise InputError(f"weights: expected at least 3 points of non-zero weight per shape, "
                             f"got {int(n_active[b])} in batch element {b}")
    return TPSSolution(pre, _solve_raw(pre, dst, float(regularization), weights))


def _wide(dtype: torch.dtype) -> torch.dtype:
    # The r^2 log r^2 basis cancels large terms against the affine part: float32 loses pixels on
    # a 150-point fit, so the solve and the evaluation run in float64.
    return torch.float64 if dtype in (torch.float16, torch.bfloat16, torch.float32) else dtype


def _precompute(src: torch.Tensor) -> TPSPrecomputation:
    B, N, _ = src.shape
    # Normalise for conditioning: x' = (x - c) / s, s^2 the mean squared pairwise distance,
    # sum_ij |x_i - x_j|^2 / (N (N - 1)) = 2 sum_i |x_i - c|^2 / (N - 1) (no N x N pass).
    centre = src.mean(1, keepdim=True)
    q = src - centre
    q2 = (q * q).sum(-1, keepdim=True)
    s = torch.sqrt(2.0 * q2.sum((1, 2)) / (N - 1)).clamp_min(torch.finfo(src.dtype).tiny ** 0.25)
    p = q / s[:, None, None]
    L = torch.zeros(B, N + 3, N + 3, dtype=src.dtype, device=src.device)
    P = torch.cat([torch.ones(B, N, 1, dtype=src.dtype, device=src.device), p], dim=2)
    if src.requires_grad:
        K = tps_kernel(_sqdist(p, p))
        L = torch.cat([torch.cat([K, P], dim=2), torch.cat([P.transpose(1, 2), L[:, :3, :3]], dim=2)], dim=1)
    else:
        K = L[:, :N, :N]
        K.copy_(_sqdist(p, p))  # the kernel U(d2) = d2 log d2 of the normalised points, in place
        K.mul_(torch.log(torch.where(K > 0, K, torch.ones_like(K))))
        L[:, :N, N:] = P
        L[:, N:, :N] = P.transpose(1, 2)
    return TPSPrecomputation(src, L[:, :N, :N], P, q2 / (s * s)[:, None, None], centre, s, L)


def _solve_raw(pre: TPSPrecomputation, dst: torch.Tensor, regularization: float,
               weights: Optional[torch.Tensor]) -> torch.Tensor:
    """``(B, N + 3, 2)`` coefficients ``[w; a]`` in normalised units (``w`` exactly 0 for weight-0 points)."""
    B, N, _ = pre.src.shape
    dt = pre.src.dtype
    # lambda = regularization * mean_d2 in original units; in normalised units (mean_d2' = 1, and the
    # bending energy scales by 1/s^2) the same smoothness is lambda' = regularization itself.
    active = None if weights is None else weights > 0
    if (pre.L.device.type == "cpu" and dt == torch.float64 and B * N * N >= 2 * 100 * 100
            and not (pre.L.requires_grad or dst.requires_grad or (weights is not None and weights.requires_grad))):
        sol = _lapack_tps(pre, dst, regularization, weights, active)
    else:
        sol = _torch_tps(pre, dst, regularization, weights, active)
    if has_values(sol) and not bool(torch.isfinite(sol).all()):
        raise ConvergenceError("fit_tps: the thin-plate spline system gave non-finite coefficients "
                               "(are the weighted src points collinear or repeated?)")
    if active is not None:
        # exactly 0 for ignored points, not solver round-off
        sol = torch.cat([sol[:, :N] * active[..., None], sol[:, N:]], dim=1)
    return sol


def _lapack_tps(pre: TPSPrecomputation, dst, regularization: float, weights, active) -> torch.Tensor:
    """:func:`_torch_tps` by LAPACK's dgesv, building each system in the Fortran-ordered copy dgesv needs.

    ``pre.L`` is exactly symmetric, so its C-ordered matrices read as Fortran-ordered are the same
    matrices: one contiguous copy per system, modified in place (regulariser on the diagonal,
    inactive rows set to the identity) and factored in place; systems are shared over a few threads
    (LAPACK releases the GIL). Near-singular systems (a pivot below n * eps of the largest) are
    left to torch, which raises on a singular one as before.
    """
    import numpy as np
    from scipy.linalg.lapack import dgesv

    B, N, _ = pre.src.shape
    n = N + 3
    Ln = pre.L.detach().numpy()
    diag = np.zeros((B, N))
    if regularization > 0:
        diag[:] = regularization if weights is None else (
            regularization / torch.where(active, weights, torch.ones_like(weights))).detach().numpy()
    act = None if active is None else active.numpy()
    rhs = np.zeros((B, n, 2))
    rhs[:, :N] = dst.detach().numpy()
    if act is not None:
        rhs[:, :N] *= act[..., None]
    out = np.empty((B, n, 2))
    eps_n = n * np.finfo(np.float64).eps
    ii = np.arange(N)

    def system(i: int) -> np.ndarray:
        A = Ln[i].T.copy(order="F")  # == L[i] (symmetric), Fortran-ordered
        A[ii, ii] += diag[i]
        if act is not None and not act[i].all():
            off = np.flatnonzero(~act[i])
            A[off, :] = 0.0
            A[off, off] = 1.0
        return A

    def solve(i0: int, i1: int) -> None:
        for i in range(i0, i1):
            lu, _, x, info = dgesv(system(i), rhs[i], overwrite_a=1)
            u = np.abs(np.diagonal(lu))
            if info != 0 or not u.min() > u.max() * eps_n:
                out[i] = torch.linalg.solve(torch.from_numpy(np.ascontiguousarray(system(i))),
                                            torch.from_numpy(rhs[i])).numpy()
            else:
                out[i] = x

    workers = min(B // 2, torch.get_num_threads(), 4)
    try:
        if workers > 1:
            from ..core.threads import shared_pool

            bounds = np.linspace(0, B, workers + 1).astype(int)
            list(shared_pool().map(lambda k: solve(bounds[k], bounds[k + 1]), range(workers)))
        else:
            solve(0, B)
    except RuntimeError as exc:  # torch.linalg.LinAlgError subclasses RuntimeError
        raise ConvergenceError(f"fit_tps: singular thin-plate spline system (are the weighted src points "
                               f"collinear or repeated?): {exc}") from None
    return torch.from_numpy(out)


def _torch_tps(pre: TPSPrecomputation, dst, regularization: float, weights, active) -> torch.Tensor:
    B, N, _ = pre.src.shape
    dt = pre.src.dtype
    L = pre.L.clone()
    diag = L.diagonal(dim1=1, dim2=2)[:, :N]  # a view: writes go to L
    if regularization > 0:
        if weights is None:
            diag += regularization
        else:
            diag += regularization / torch.where(active, weights, torch.ones_like(weights))
    rhs = torch.zeros(B, N + 3, 2, dtype=dt, device=pre.src.device)
    if active is None:
        rhs[:, :N] = dst
    else:
        # Inactive rows: kernel_i = 0, right-hand side 0.
        rhs[:, :N] = dst * active[..., None]
        off = torch.nonzero(~active)
        if off.shape[0]:
            b_i, i_i = off[:, 0], off[:, 1]
            L[b_i, i_i] = 0.0
            L[b_i, i_i, i_i] = 1.0
    try:
        return _batched_solve(L, rhs)
    except RuntimeError as exc:  # torch.linalg.LinAlgError subclasses RuntimeError
        raise ConvergenceError(f"fit_tps: singular thin-plate spline system (are the weighted src points "
                               f"collinear or repeated?): {exc}") from None


def _to_tps(pre: TPSPrecomputation, sol: torch.Tensor) -> TPS:
    """The spline in original units from the coefficients of :func:`_solve_raw`."""
    N = pre.src.shape[1]
    w, a = sol[:, :N], sol[:, N:]  # f(x) = a0 + x' @ A' + sum w U(|x' - p'|)
    # Back to original units: U(|x'-p'|) = U(|x-p|)/s^2 - log(s^2) |x'-p'|^2, and
    # sum_i w_i |x'-p'_i|^2 = sum_i w_i |p'_i|^2 by the constraints sum w = 0, sum w p' = 0.
    s2 = (pre.s * pre.s)[:, None, None]
    kernel = w / s2
    lin = a[:, 1:] / pre.s[:, None, None]
    const = a[:, :1] - torch.log(s2) * (w * pre.p2).sum(1, keepdim=True)
    trans = const - pre.centre @ lin
    return TPS(control=pre.src, kernel=kernel, affine=torch.cat([trans, lin], dim=1))


def _batched_solve(A: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``torch.linalg.solve`` over a batch, one matrix at a time where batching is unsafe or slow.

    With torch 2.13's CPU build (MKL), a batched solve of B >= 2 systems of size >= ~150 with more
    than one intra-op thread fails ("oneMKL ERROR: Parameter 6 was incorrect on entry to DLASWP")
    or hangs; single systems are fine. Without gradients, CPU float64 systems go to LAPACK's
    ``dgesv`` (scipy) one at a time: at 153 unknowns it is ~1.3x faster than ``torch.linalg.solve``
    and ~2x faster than a batched single-thread solve (the LU is latency-bound at this size).
    """
    B, n = A.shape[0], A.shape[-1]
    if A.device.type == "cpu" and A.dtype == torch.float64 and not (A.requires_grad or b.requires_grad):
        import numpy as np

        An, bn = A.detach().numpy(), b.detach().numpy()
        out = torch.empty(B, n, b.shape[-1], dtype=A.dtype, device=A.device)  # the CPU (the branch's test)
        on = out.numpy()
        workers = min(B // 2, torch.get_num_threads(), 4)
        if workers > 1:  # LAPACK releases the GIL: a few threads, each solving a share of the batch
            from ..core.threads import shared_pool

            bounds = np.linspace(0, B, workers + 1).astype(int)
            list(shared_pool().map(lambda k: _dgesv_range(A, b, An, bn, on, out, n, bounds[k], bounds[k + 1]),
                             range(workers)))
        else:
            _dgesv_range(A, b, An, bn, on, out, n, 0, B)
        return out
    if B == 1 or n < 100 or A.device.type != "cpu":
        return torch.linalg.solve(A, b)
    return torch.stack([torch.linalg.solve(A[i], b[i]) for i in range(B)])


def _dgesv_range(A, b, An, bn, on, out, n: int, i0: int, i1: int) -> None:
    """Solves systems i0..i1-1 of :func:`_batched_solve` by LAPACK's dgesv into ``out`` (numpy view ``on``)."""
    import numpy as np
    from scipy.linalg.lapack import dgesv

    for i in range(i0, i1):
        lu, _, x, info = dgesv(An[i], bn[i])  # copies the C-ordered input to Fortran order
        # MKL's LU (torch) meets exact zero pivots where OpenBLAS's leaves round-off: where a
        # pivot is below n * eps of the largest (a sound, moderately regularised TPS system
        # has ~1e-4), torch decides (it raises on a singular system, as before).
        u = np.abs(np.diagonal(lu))
        if info != 0 or not u.min() > u.max() * n * np.finfo(np.float64).eps:
            out[i] = torch.linalg.solve(A[i], b[i])
        else:
            on[i] = x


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
