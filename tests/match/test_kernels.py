"""The compiled CPU kernels against scipy and against the torch path they replace."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from horse_shapes import bend, horse_contour
from scipy.optimize import linear_sum_assignment

from torchretarget.core.errors import ConvergenceError, InputError
from torchretarget.match import match_shapes, shape_context
from torchretarget.match import kernels
from torchretarget.warp import tps_transform

pytestmark = pytest.mark.skipif(not kernels.available(), reason="numba is not importable")


def row_lists(cost: np.ndarray, threshold: float):
    """The ``ptr, cols, vals`` input of ``_assign_with_dummies``, built naively."""
    N, M = cost.shape
    ptr, cols, vals = [0], [], []
    for i in range(N):
        for j in range(M):
            if cost[i, j] < threshold:
                cols.append(j)
                vals.append(cost[i, j])
        cols.append(M + i)
        vals.append(threshold)
        ptr.append(len(cols))
    return np.array(ptr, dtype=np.int64), np.array(cols + [0], dtype=np.int64), np.array(vals + [0.0])


@pytest.mark.parametrize("ties", [False, True])
def test_sparse_assignment_is_optimal_like_scipy(ties):
    rng = np.random.default_rng(1)
    threshold = 0.5
    for _ in range(150):
        N, M = (int(v) for v in rng.integers(1, 30, size=2))
        cost = rng.random((N, M)) * rng.choice([0.5, 1.0, 3.0])
        if ties:
            cost = np.round(cost * 4) / 4
        col4row = np.empty(N, dtype=np.int64)
        assert kernels._assign_with_dummies(*row_lists(cost, threshold), M, col4row)
        matched = col4row[col4row < M]
        assert len(set(matched.tolist())) == len(matched), "a column taken twice"
        assert all(cost[i, j] < threshold for i, j in enumerate(col4row) if j < M)
        got = sum(cost[i, j] if j < M else threshold for i, j in enumerate(col4row))
        # Reference: scipy on the dense problem with one private dummy column per row.
        big = np.full((N, M + N), 1e9)
        big[:, :M] = np.where(cost < threshold, cost, 1e9)
        big[np.arange(N), M + np.arange(N)] = threshold
        r, c = linear_sum_assignment(big)
        assert got == pytest.approx(big[r, c].sum(), abs=1e-9)


def horse(n=150):
    return horse_contour(n, dtype=torch.float64)[0].numpy().copy()


@pytest.mark.parametrize("bins", [(5, 12), (8, 4), (3, 5), (1, 1)])
def test_histograms_equal_the_torch_shape_context(bins):
    nr, na = bins
    p = horse() + np.random.default_rng(0).normal(0, 0.2, (150, 2))
    p[10] = p[11]  # a coincident pair: angle 0, as atan2(0, 0)
    p[20:23, 1] = p[20, 1]  # offsets along the axes: on sector boundaries
    p[30:33, 0] = p[30, 0]
    counts, totals = np.empty((150, nr * na)), np.empty(150)
    kernels._histograms(p, nr, na, 0.125, 2.0, False, kernels._sector_bounds(na), counts, totals)
    ref = shape_context(torch.tensor(p)[None], n_radial=nr, n_angular=na)[0].numpy()
    np.testing.assert_array_equal(counts.sum(1), totals)
    np.testing.assert_allclose(counts / np.maximum(totals, 1)[:, None], ref, atol=1e-12)


def test_rotation_invariant_histograms_differ_only_on_the_tangent():
    # A point's two neighbours lie along its tangent, at angles 0 and pi: sector boundaries. Which
    # side round-off puts them may differ from the torch op's atan2; nothing else may.
    p = horse()
    counts, totals = np.empty((150, 60)), np.empty(150)
    kernels._histograms(p, 5, 12, 0.125, 2.0, True, kernels._sector_bounds(12), counts, totals)
    ref = shape_context(torch.tensor(p)[None], rotation_invariant=True)[0].numpy() * totals[:, None]
    diff = np.abs(counts - np.round(ref))
    assert diff.sum(1).max() <= 4  # both neighbours moved to the next sector, at most
    assert (diff.sum(1) > 0).mean() < 0.2


def torch_path(*args, **kw):
    return match_shapes(*args, backend="torch", **kw)


@pytest.mark.parametrize("options", [{}, dict(n_radial=8, n_angular=4), dict(locality=0.0),
                                     dict(rotation_invariant=True), dict(regularization=0.05),
                                     dict(outlier_cost=0.1)])
def test_compiled_path_agrees_with_the_torch_path(options):
    h = torch.tensor(horse(), dtype=torch.float64)[None]
    src = torch.cat([h, bend(h, 0.001), h + 3.0])
    # The third pair: shuffled points, or (tangents need the contour order) a copy turned 30 degrees.
    c, s = np.cos(np.pi / 6), np.sin(np.pi / 6)
    third = (h @ torch.tensor([[c, s], [-s, c]], dtype=torch.float64) if options.get("rotation_invariant")
             else h[:, torch.randperm(150)])
    dst = torch.cat([bend(h, 0.0015), bend(h, -0.001) + 0.3 * torch.randn(1, 150, 2, dtype=torch.float64), third])
    fast = match_shapes(src, dst, **options)
    ref = torch_path(src, dst, **options)
    agree = (fast.indices == ref.indices).double().mean()
    assert agree >= 0.99
    if agree == 1:
        torch.testing.assert_close(fast.warped, ref.warped, atol=1e-6, rtol=0)
        # Bins are found in float32 here: a neighbour on a bin boundary may fall the other way.
        torch.testing.assert_close(fast.cost, ref.cost, atol=2e-3, rtol=0)
        probe = torch.rand(3, 40, 2, dtype=torch.float64) * 300
        torch.testing.assert_close(tps_transform(fast.tps, probe), tps_transform(ref.tps, probe), atol=1e-5, rtol=0)
    else:  # a tie broken differently: the matches still fit as well
        assert (fast.warped - ref.warped).norm(dim=-1).mean() < 0.5
    torch.testing.assert_close(fast.inlier_fraction, ref.inlier_fraction, atol=0.03, rtol=0)


def test_compiled_path_handles_different_point_counts_and_float32():
    h = torch.tensor(horse(150), dtype=torch.float32)[None]
    d = bend(torch.tensor(horse(130), dtype=torch.float32)[None], 0.001)
    fast = match_shapes(h, d)
    ref = torch_path(h, d)
    assert fast.warped.dtype == torch.float32 and fast.tps.kernel.dtype == torch.float32
    assert fast.indices.shape == (1, 150) and int(fast.indices.max()) < 130
    assert (fast.indices == ref.indices).double().mean() >= 0.98
    assert (fast.warped - ref.warped).norm(dim=-1).max() < 0.5


def test_compiled_path_raises_on_a_singular_spline():
    # Unregularised, with every point doubled: the spline system has equal rows.
    h = torch.tensor(horse(75), dtype=torch.float64)[None]
    src = h.repeat_interleave(2, dim=1)
    with pytest.raises(ConvergenceError, match="thin-plate spline"):
        match_shapes(src, src + 1.0, regularization=0.0)


def test_will_compile_is_false_once_the_kernel_ran():
    h = torch.tensor(horse(40), dtype=torch.float64)[None]
    match_shapes(h, h + 1.0)
    assert kernels.match_pair.signatures and not kernels.will_compile()


def test_backend_is_an_argument():
    h = torch.tensor(horse(), dtype=torch.float64)[None]
    d = bend(h, 0.001)
    auto, numba_, torch_ = (match_shapes(h, d, backend=b) for b in ("auto", "numba", "torch"))
    assert torch.equal(auto.indices, numba_.indices) and torch.equal(auto.indices, torch_.indices)
    with pytest.raises(InputError, match="backend='numba': the compiled path runs method='hungarian'.*'sinkhorn'"):
        match_shapes(h, d, method="sinkhorn", backend="numba")
    with pytest.raises(InputError, match="backend: expected 'auto', 'torch' or 'numba', got 'cuda'"):
        match_shapes(h, d, backend="cuda")


def test_tracking_passes_the_backend_down():
    from torchretarget.synthetic.cartoon import synthetic_cartoon
    from torchretarget.track import track_keypoints

    clip = synthetic_cartoon(n_frames=3, width=96, height=96)
    a, b = (track_keypoints(clip.images, clip.joints[0], backend=be).keypoints for be in ("numba", "torch"))
    assert torch.allclose(a, b, atol=1e-3)
    with pytest.raises(InputError, match="backend='numba'"):
        track_keypoints(clip.images, clip.joints[0], backend="numba", method="sinkhorn")
