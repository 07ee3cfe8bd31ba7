"""Assignment with dummies: brute force, the augmented square matrix, Sinkhorn marginals and gradients."""
from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch
from scipy.optimize import linear_sum_assignment

from torchretarget.core.errors import InputError
from torchretarget.match import hungarian_match, sinkhorn_match

D64 = torch.float64


def objective(cost, idx, eps):
    """sum of matched costs + eps per unmatched row and per unmatched column."""
    n, m = cost.shape
    used = [j for j in idx if j >= 0]
    assert len(used) == len(set(used)), "a column was matched twice"
    return sum(cost[i, j] for i, j in enumerate(idx) if j >= 0) + eps * (n - len(used)) + eps * (m - len(used))


def brute_force(cost, eps):
    n, m = cost.shape
    best = None
    for choice in itertools.product(range(-1, m), repeat=n):
        used = [j for j in choice if j >= 0]
        if len(used) != len(set(used)):
            continue
        v = objective(cost, choice, eps)
        if best is None or v < best[0]:
            best = (v, choice)
    return best


@pytest.mark.parametrize("n,m", [(1, 1), (2, 3), (3, 2), (3, 3), (4, 3), (2, 4)])
def test_hungarian_equals_brute_force(n, m):
    for eps in [0.05, 0.25, 0.6]:
        cost = torch.rand(4, n, m, dtype=D64)
        idx = hungarian_match(cost, eps)
        assert idx.shape == (4, n) and idx.dtype == torch.int64
        for b in range(4):
            c = cost[b].numpy()
            best, choice = brute_force(c, eps)
            assert objective(c, idx[b].tolist(), eps) == pytest.approx(best, abs=1e-12)
            assert idx[b].tolist() == list(choice)  # random costs: the optimum is unique


def test_hungarian_equals_augmented_square_matrix():
    """The clipped rectangular problem has the optimum of Belongie's augmented square matrix."""
    eps = 0.2
    cost = torch.rand(3, 20, 26, dtype=D64) * 0.8
    cost[:, :4] = 0.5 + 0.5 * torch.rand(3, 4, 26, dtype=D64)  # rows with no affordable partner
    idx = hungarian_match(cost, eps)
    for b in range(3):
        c = cost[b].numpy()
        n, m = c.shape
        aug = np.zeros((n + m, m + n))
        aug[:n, :m] = c
        aug[:n, m:] = eps
        aug[n:, :m] = eps
        rows, cols = linear_sum_assignment(aug)
        ref = [int(j) if j < m else -1 for j in cols[:n]]
        assert objective(c, idx[b].tolist(), eps) == pytest.approx(aug[rows, cols].sum(), abs=1e-12)
        assert idx[b].tolist() == ref
    assert bool((idx == -1).any()) and bool((idx >= 0).any())


def test_hungarian_recovers_permutation_and_rejects_expensive_pairs():
    perm = torch.randperm(30)
    cost = torch.full((1, 30, 30), 0.9)
    cost[0, torch.arange(30), perm] = 0.01
    cost[0, 5, perm[5]] = 0.7  # more than 2 * outlier_cost: both points become outliers
    idx = hungarian_match(cost, 0.25)
    expected = perm.clone()
    expected[5] = -1
    assert torch.equal(idx[0], expected)
    inf = cost.clone()
    inf[0, 0, perm[0]] = float("inf")
    assert int(hungarian_match(inf, 0.25)[0, 0]) == -1


def test_sinkhorn_marginals_and_dustbins():
    N, M = 12, 15
    cost = torch.rand(3, N, M, dtype=D64)
    res = sinkhorn_match(cost, 0.3, epsilon=0.05, iterations=300)
    P = res.plan
    assert P.shape == (3, N + 1, M + 1)
    assert float(P.min()) >= 0
    torch.testing.assert_close(P.sum(1)[:, :M], torch.ones(3, M, dtype=D64), atol=1e-10, rtol=0)
    torch.testing.assert_close(P.sum(1)[:, M], torch.full((3,), float(N), dtype=D64), atol=1e-10, rtol=0)
    torch.testing.assert_close(P.sum(2)[:, :N], torch.ones(3, N, dtype=D64), atol=1e-6, rtol=0)
    torch.testing.assert_close(P.sum(2)[:, N], torch.full((3,), float(M), dtype=D64), atol=1e-6, rtol=0)
    assert res.indices.shape == (3, N) and res.indices.dtype == torch.int64
    assert int(res.indices.min()) >= -1 and int(res.indices.max()) < M


def test_sinkhorn_tends_to_hungarian_at_small_epsilon():
    cost = torch.rand(4, 10, 10, dtype=D64) * 0.6
    hung = hungarian_match(cost, 0.2)
    sink = sinkhorn_match(cost, 0.2, epsilon=0.002, iterations=2000)
    assert float((sink.indices == hung).double().mean()) >= 0.95
    # The plan's cost approaches the optimum.
    aug = torch.cat([torch.cat([cost, torch.full((4, 10, 1), 0.2, dtype=D64)], 2),
                     torch.cat([torch.full((4, 1, 10), 0.2, dtype=D64), torch.zeros(4, 1, 1, dtype=D64)], 2)], 1)
    plan_cost = (sink.plan * aug).sum((1, 2))
    opt = torch.tensor([objective(cost[b].numpy(), hung[b].tolist(), 0.2) for b in range(4)], dtype=D64)
    assert float((plan_cost - opt).abs().max()) < 0.05


def test_sinkhorn_outliers_go_to_the_dustbin():
    cost = torch.full((1, 6, 5), 0.95)
    for i in range(5):
        cost[0, i, i] = 0.02
    res = sinkhorn_match(cost, 0.25)
    assert res.indices[0].tolist() == [0, 1, 2, 3, 4, -1]
    assert float(res.plan[0, 5, 5]) > 0.9  # row 5's mass sits in the dustbin column


def test_sinkhorn_scaling_and_log_domain_agree():
    from torchretarget.match.assign import _sinkhorn

    cost = torch.rand(2, 9, 11, dtype=D64)
    lin = _sinkhorn(cost, 0.3, 0.05, 50, log_domain=False)
    log = _sinkhorn(cost, 0.3, 0.05, 50, log_domain=True)
    torch.testing.assert_close(lin.plan, log.plan, atol=1e-10, rtol=1e-8)
    # A tiny epsilon takes the log domain and still gives a finite plan with exact column sums.
    tiny = sinkhorn_match(cost, 0.3, epsilon=1e-4, iterations=50)
    assert bool(torch.isfinite(tiny.plan).all())
    torch.testing.assert_close(tiny.plan.sum(1)[:, :11], torch.ones(2, 11, dtype=D64))


def test_sinkhorn_gradcheck_float64():
    cost = torch.rand(1, 3, 4, dtype=D64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda c: sinkhorn_match(c, 0.3, epsilon=0.1, iterations=20).plan, (cost,))
    tiny = torch.rand(1, 3, 4, dtype=D64, requires_grad=True)  # the log-domain path
    assert torch.autograd.gradcheck(lambda c: sinkhorn_match(c, 0.3, epsilon=0.002, iterations=10).plan, (tiny,))


def test_bad_input_raises_named_errors():
    with pytest.raises(InputError, match="cost"):
        hungarian_match(torch.rand(3, 3), 0.2)
    with pytest.raises(InputError, match="outlier_cost"):
        hungarian_match(torch.rand(1, 3, 3), 0.0)
    with pytest.raises(InputError, match="NaN"):
        hungarian_match(torch.full((1, 2, 2), float("nan")), 0.2)
    with pytest.raises(InputError, match="epsilon"):
        sinkhorn_match(torch.rand(1, 3, 3), 0.2, epsilon=0)
    with pytest.raises(InputError, match="iterations"):
        sinkhorn_match(torch.rand(1, 3, 3), 0.2, iterations=0)
    with pytest.raises(InputError, match="inf"):
        sinkhorn_match(torch.full((1, 2, 2), float("inf")), 0.2)


def test_hungarian_batch_over_threads_equals_one_by_one():
    """A batch is split over a few threads (scipy releases the GIL): the same result as pair by pair."""
    g = torch.Generator().manual_seed(5)
    cost = torch.rand(7, 30, 25, generator=g, dtype=torch.float64)
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        batched = hungarian_match(cost, 0.3)
    finally:
        torch.set_num_threads(threads)
    one = torch.cat([hungarian_match(cost[b:b + 1], 0.3) for b in range(7)])
    assert torch.equal(batched, one)
