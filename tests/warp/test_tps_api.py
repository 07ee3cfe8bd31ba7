"""One TPS precompute/solve API: fit_tps and the matching's rounds both go through it."""
import pytest
import torch

from torchretarget.core.errors import InputError
from torchretarget.warp import bending_energy, fit_tps, tps_precompute, tps_solve, tps_transform


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("n", [12, 120])  # 120: the LAPACK route, 12: the torch one
def test_precompute_once_solve_many_equals_fit_tps(dtype, n):
    g = torch.Generator().manual_seed(0)
    src = torch.rand(3, n, 2, generator=g, dtype=torch.float64).to(dtype) * 100
    dst = src + torch.randn(3, n, 2, generator=g, dtype=torch.float64).to(dtype)
    w = (torch.rand(3, n, generator=g) > 0.2).to(dtype)
    pre = tps_precompute(src)
    for reg, weights in ((0.0, None), (0.1, w), (1.0, w)):
        sol = tps_solve(pre, dst, reg, weights)
        ref = fit_tps(src, dst, reg, weights)
        tps = sol.spline()
        assert tps.kernel.dtype == dtype and tps.control.dtype == dtype
        for a, b in zip(tps, ref):
            torch.testing.assert_close(a, b, rtol=0, atol=0)
        # float32 coefficients of an unregularised noisy fit move the map by ~0.01 px (fit_tps's docstring)
        torch.testing.assert_close(sol.warp_controls(), tps_transform(ref, src), rtol=0,
                                   atol=5e-2 if dtype == torch.float32 else 1e-8)
    # the interpolating spline reproduces its targets and an affine map bends nothing
    exact = tps_solve(pre, dst.double().to(dtype), 0.0).warp_controls()
    torch.testing.assert_close(exact.double(), dst.double(), rtol=0, atol=1e-2 if dtype == torch.float32 else 1e-8)
    affine = tps_solve(pre, src * 2 + 3, 0.0).spline()
    assert float(bending_energy(affine).abs().max()) < 1e-6 * 4e4


def test_solve_checks_what_the_precomputation_does_not_know():
    pre = tps_precompute(torch.rand(2, 5, 2, dtype=torch.float64))
    with pytest.raises(InputError, match=r"dst: expected shape 2x5x2, got \(2, 4, 2\)"):
        tps_solve(pre, torch.rand(2, 4, 2))
    with pytest.raises(InputError, match="at least 3 points of non-zero weight"):
        tps_solve(pre, torch.rand(2, 5, 2), 0.1, torch.tensor([[1.0, 1, 1, 1, 1], [1, 1, 0, 0, 0]]))
    with pytest.raises(InputError, match="src: expected at least 3 points"):
        tps_precompute(torch.rand(1, 2, 2))
