"""Thin-plate splines: closed forms, a naive reference solve, kornia, gradients, bad input."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from torchretarget.core.errors import ConvergenceError, InputError
from torchretarget.warp import TPS, bending_energy, fit_tps, tps_transform

D64 = torch.float64


def _pts(B=2, N=25, scale=100.0):
    return torch.rand(B, N, 2, dtype=D64) * scale


def _naive_fit(src, dst, reg, weights):
    """The weighted smoothing-spline system built entry by entry in numpy (one shape)."""
    src, dst, w = np.asarray(src), np.asarray(dst), np.asarray(weights)
    n = len(src)

    def U(r2):
        return r2 * np.log(r2) if r2 > 0 else 0.0

    d2 = [[float(np.sum((src[i] - src[j]) ** 2)) for j in range(n)] for i in range(n)]
    lam = reg * sum(sum(row) for row in d2) / (n * (n - 1))
    L = np.zeros((n + 3, n + 3))
    rhs = np.zeros((n + 3, 2))
    for i in range(n):
        for j in range(n):
            L[i, j] = U(d2[i][j])
        L[i, i] += lam / w[i]
        L[i, n:] = [1.0, src[i, 0], src[i, 1]]
        L[n:, i] = [1.0, src[i, 0], src[i, 1]]
        rhs[i] = dst[i]
    sol = np.linalg.solve(L, rhs)
    return sol[:n], sol[n:]


def _naive_eval(src, kernel, affine, q):
    out = np.zeros((len(q), 2))
    for m, x in enumerate(q):
        v = affine[0] + x @ affine[1:]
        for i, c in enumerate(src):
            r2 = float(np.sum((x - c) ** 2))
            v = v + (r2 * np.log(r2) if r2 > 0 else 0.0) * kernel[i]
        out[m] = v
    return out


@pytest.mark.parametrize("reg", [0.0, 0.5, 100.0])
def test_affine_map_reproduced_exactly_with_zero_bending(reg):
    src = _pts()
    A = torch.tensor([[1.3, 0.4], [-0.25, 0.8]], dtype=D64)
    t = torch.tensor([7.0, -3.0], dtype=D64)
    tps = fit_tps(src, src @ A + t, regularization=reg)
    q = _pts(N=40, scale=150.0) - 25
    torch.testing.assert_close(tps_transform(tps, q), q @ A + t, atol=1e-8, rtol=0)
    torch.testing.assert_close(tps.affine[:, 1:], A.expand(2, 2, 2), atol=1e-10, rtol=0)
    assert float(tps.kernel.abs().max()) < 1e-10
    bent = fit_tps(src, src + torch.randn_like(src) * 5)
    assert float(bending_energy(tps).abs().max()) < 1e-12 * float(bending_energy(bent).min())


def test_interpolates_control_points_without_regularisation():
    src = _pts(B=3, N=40)
    dst = src + torch.randn_like(src) * 8
    tps = fit_tps(src, dst)
    torch.testing.assert_close(tps_transform(tps, src), dst, atol=1e-8, rtol=0)
    assert tps.control is src or torch.equal(tps.control, src)


def test_regularised_weighted_fit_matches_naive_system():
    src = _pts(B=1, N=12)
    dst = src + torch.randn_like(src) * 4
    w = torch.rand(1, 12, dtype=D64) * 0.9 + 0.1
    tps = fit_tps(src, dst, regularization=0.3, weights=w)
    k_ref, a_ref = _naive_fit(src[0].numpy(), dst[0].numpy(), 0.3, w[0].numpy())
    np.testing.assert_allclose(tps.kernel[0].numpy(), k_ref, rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(tps.affine[0].numpy(), a_ref, rtol=1e-7, atol=1e-9)
    q = _pts(B=1, N=9)
    ref_q = _naive_eval(src[0].numpy(), k_ref, a_ref, q[0].numpy())
    np.testing.assert_allclose(tps_transform(tps, q)[0].numpy(), ref_q, rtol=1e-7, atol=1e-8)
    # Bending energy against its definition w^T K w.
    Kn = np.array([[(lambda r2: r2 * np.log(r2) if r2 > 0 else 0.0)(float(np.sum((a - b) ** 2)))
                    for b in src[0].numpy()] for a in src[0].numpy()])
    ref = sum(k_ref[:, d] @ Kn @ k_ref[:, d] for d in range(2))
    assert float(bending_energy(tps)[0]) == pytest.approx(ref, rel=1e-7)
    assert ref > 0


def test_matches_kornia_unregularised():
    import warnings

    kornia_tps = pytest.importorskip("kornia.geometry.transform")
    src = _pts(B=2, N=30)
    dst = src + torch.randn_like(src) * 6
    q = _pts(B=2, N=50)
    ours = tps_transform(fit_tps(src, dst), q)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # kornia's notice about kernel centres
        kernel, affine = kornia_tps.get_tps_transform(src, dst)
    ref = kornia_tps.warp_points_tps(q, src, kernel, affine)
    torch.testing.assert_close(ours, ref, atol=1e-7, rtol=0)
    # Same layout; kornia's kernel r^2 log r is half of ours, so its weights are twice ours.
    torch.testing.assert_close(affine, fit_tps(src, dst).affine, atol=1e-8, rtol=0)
    torch.testing.assert_close(kernel, 2 * fit_tps(src, dst).kernel, atol=1e-10, rtol=1e-6)


def test_regularisation_trades_fit_for_smoothness_and_tends_to_least_squares_affine():
    src = _pts(B=1, N=30)
    dst = src + torch.randn_like(src) * 6
    energies, residuals = [], []
    for reg in [0.0, 0.01, 0.1, 1.0, 10.0]:
        tps = fit_tps(src, dst, regularization=reg)
        energies.append(float(bending_energy(tps)))
        residuals.append(float((tps_transform(tps, src) - dst).norm(dim=-1).mean()))
    assert all(a > b for a, b in zip(energies, energies[1:]))
    assert all(a < b for a, b in zip(residuals, residuals[1:]))
    tps = fit_tps(src, dst, regularization=1e9)
    X = np.concatenate([np.ones((30, 1)), src[0].numpy()], 1)
    coef = np.linalg.lstsq(X, dst[0].numpy(), rcond=None)[0]
    np.testing.assert_allclose(tps.affine[0].numpy(), coef, rtol=1e-5, atol=1e-5)


def test_regulariser_is_scale_free():
    src = _pts(B=1, N=20, scale=1.0)
    dst = src + torch.randn_like(src) * 0.05
    q = _pts(B=1, N=10, scale=1.0)
    small = tps_transform(fit_tps(src, dst, regularization=0.2), q)
    big = tps_transform(fit_tps(src * 250, dst * 250, regularization=0.2), q * 250)
    torch.testing.assert_close(big, small * 250, atol=1e-7, rtol=1e-9)


def test_zero_weights_equal_removing_the_points():
    src = _pts(B=2, N=20)
    dst = src + torch.randn_like(src) * 3
    w = torch.ones(2, 20, dtype=D64)
    w[0, [1, 4, 9]] = 0
    w[1, [0, 19]] = 0
    garbage = dst.clone()
    garbage[w == 0] = 1e5  # dummies' targets must not matter
    q = _pts(B=1, N=15)
    for reg in [0.0, 0.2]:
        tps = fit_tps(src, garbage, regularization=reg, weights=w)
        for b in range(2):
            keep = w[b] > 0
            # The regulariser is scaled by the mean squared distance of all of src: rescale for the subset.
            d_all = torch.cdist(src[b:b + 1], src[b:b + 1]).pow(2).sum() / (20 * 19)
            sub = src[b:b + 1, keep]
            n = sub.shape[1]
            d_sub = torch.cdist(sub, sub).pow(2).sum() / (n * (n - 1))
            ref = fit_tps(sub, dst[b:b + 1, keep], regularization=float(reg * d_all / d_sub))
            torch.testing.assert_close(tps_transform(TPS(*(t[b:b + 1] for t in tps)), q), tps_transform(ref, q),
                                       atol=1e-7, rtol=0)
            assert float(tps.kernel[b, ~keep].abs().max()) == 0.0


def test_batched_equals_one_by_one_and_float32_is_accurate():
    src = _pts(B=4, N=150, scale=120.0)
    dst = src + torch.randn_like(src) * 4
    q = _pts(B=4, N=30, scale=120.0)
    batched = tps_transform(fit_tps(src, dst, regularization=0.1), q)
    for b in range(4):
        one = tps_transform(fit_tps(src[b:b + 1], dst[b:b + 1], regularization=0.1), q[b:b + 1])
        torch.testing.assert_close(batched[b:b + 1], one, atol=1e-9, rtol=0)
    f32 = tps_transform(fit_tps(src.float(), dst.float(), regularization=0.1), q.float())
    assert float((f32.double() - batched).abs().max()) < 1e-2  # pixels


def test_gradcheck_float64():
    src = _pts(B=1, N=6, scale=10.0).requires_grad_()
    dst = (src.detach() + torch.randn(1, 6, 2, dtype=D64)).requires_grad_()
    w = (torch.rand(1, 6, dtype=D64) + 0.5).requires_grad_()
    q = _pts(B=1, N=4, scale=10.0).requires_grad_()

    def f(s, d, w, q):
        tps = fit_tps(s, d, regularization=0.1, weights=w)
        return tps_transform(tps, q), bending_energy(tps)

    assert torch.autograd.gradcheck(f, (src, dst, w, q), eps=1e-6, atol=1e-5)


def test_bad_input_raises_named_errors():
    src = _pts(B=1, N=10)
    with pytest.raises(InputError, match="src"):
        fit_tps(src[0], src[0])
    with pytest.raises(InputError, match="dst"):
        fit_tps(src, src[:, :5])
    with pytest.raises(InputError, match="regularization"):
        fit_tps(src, src, regularization=-1.0)
    with pytest.raises(InputError, match="weights"):
        fit_tps(src, src, weights=-torch.ones(1, 10))
    w = torch.zeros(1, 10)
    w[0, :2] = 1
    with pytest.raises(InputError, match="at least 3"):
        fit_tps(src, src, weights=w)
    bad = src.clone()
    bad[0, 3, 1] = float("nan")
    with pytest.raises(InputError, match="finite"):
        fit_tps(bad, src)
    line = torch.stack([torch.arange(6.0), 2 * torch.arange(6.0)], -1)[None].double()
    with pytest.raises(ConvergenceError, match="collinear"):
        fit_tps(line, line + 1)
    tps = fit_tps(src, src)
    with pytest.raises(InputError, match="points"):
        tps_transform(tps, torch.rand(2, 5, 2))


def test_large_batched_fits_are_correct_with_threads():
    """Guards the work-around for torch 2.13's MKL batched-solve failure (B >= 2, ~150+ points, 2 threads)."""
    src = _pts(B=8, N=150, scale=120.0)
    dst = src + torch.randn_like(src) * 2
    for _ in range(3):
        tps = fit_tps(src, dst)
        torch.testing.assert_close(tps_transform(tps, src), dst, atol=1e-6, rtol=0)


def test_lapack_and_torch_solves_agree_and_singular_systems_still_raise():
    """Without gradients, float64 CPU systems go to LAPACK's dgesv (over threads for batches); torch decides
    near-singular ones."""
    from torchretarget.warp.tps import _batched_solve

    g = torch.Generator().manual_seed(2)
    A = torch.randn(6, 153, 153, generator=g, dtype=D64) + 20 * torch.eye(153, dtype=D64)
    b = torch.randn(6, 153, 2, generator=g, dtype=D64)
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        x = _batched_solve(A, b)
    finally:
        torch.set_num_threads(threads)
    torch.testing.assert_close(A @ x, b, atol=1e-10, rtol=0)
    torch.testing.assert_close(x, torch.stack([torch.linalg.solve(A[i], b[i]) for i in range(6)]), atol=1e-12, rtol=0)
    S = A.clone()
    S[3, 5] = 0.0  # exactly singular: LAPACK reports it, torch raises
    with pytest.raises(RuntimeError):
        _batched_solve(S, b)
