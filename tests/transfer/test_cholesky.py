"""The reusable sparse Cholesky against dense numpy, and SPDFactor's fallback to SuperLU."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from torchretarget.core.errors import ConvergenceError
from torchretarget.transfer import _cholesky
from torchretarget.transfer._sparse import SPDFactor

pytestmark = pytest.mark.skipif(not _cholesky.available(), reason="numba cannot be imported")


def laplacian_spd(n=60, seed=0):
    """A random sparse SPD matrix: a graph Laplacian of random edges plus a positive diagonal."""
    rng = np.random.default_rng(seed)
    i = rng.integers(0, n, 4 * n)
    j = rng.integers(0, n, 4 * n)
    keep = i != j
    w = rng.uniform(0.5, 2.0, keep.sum())
    a = sp.coo_matrix((w, (i[keep], j[keep])), shape=(n, n))
    a = a + a.T
    lap = sp.diags(np.asarray(a.sum(axis=1)).ravel()) - a
    return (lap + sp.diags(rng.uniform(0.1, 1.0, n))).tocsr()


def test_symbolic_reuse_matches_dense_solves():
    a = laplacian_spd()
    first = SPDFactor(a, "test")
    analysis = first.analysis()
    assert analysis is not None and analysis.nnz >= a.shape[0]
    rng = np.random.default_rng(1)
    b = rng.standard_normal((a.shape[0], 3))
    for k in range(3):  # same pattern, other diagonal values: the correspondence's rounds
        m = (a + sp.diags(rng.uniform(0.0, 10.0 ** k, a.shape[0]))).tocsr()
        f = SPDFactor(m, "test", analysis)
        assert f._chol is not None  # the numeric Cholesky ran, not SuperLU
        np.testing.assert_allclose(f.solve(b), np.linalg.solve(m.toarray(), b), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(f.solve(b[:, 0]), np.linalg.solve(m.toarray(), b[:, 0]), rtol=1e-9, atol=1e-12)


def test_other_pattern_or_indefinite_falls_back_to_superlu():
    a = laplacian_spd()
    analysis = SPDFactor(a, "test").analysis()
    other = laplacian_spd(seed=5)  # another pattern: the analysis does not fit
    with pytest.raises(ValueError, match="pattern"):
        analysis.factor(other)
    f = SPDFactor(other, "test", analysis)
    assert f._chol is None
    b = np.ones(other.shape[0])
    np.testing.assert_allclose(f.solve(b), np.linalg.solve(other.toarray(), b), rtol=1e-9)
    with pytest.raises(ValueError, match="positive definite"):
        analysis.factor(a - 100.0 * sp.eye(a.shape[0]))
    with pytest.raises(ConvergenceError, match="singular"):
        SPDFactor(sp.csr_matrix((4, 4)), "test")


def test_correspondence_with_and_without_the_reused_analysis_agree(monkeypatch):
    import torch

    from torchretarget.transfer import correspond
    from test_correspondence import sphere

    v, f = sphere()
    tv = v * torch.tensor([1.3, 0.9, 1.0], dtype=torch.float64)
    markers = torch.tensor([[0, 0], [20, 20], [50, 50], [90, 90], [130, 130]])
    fast = correspond(v, f, tv, f, markers, progress=False)
    monkeypatch.setattr(_cholesky, "available", lambda: False)  # every round through splu, as before
    plain = correspond(v, f, tv, f, markers, progress=False)
    assert torch.equal(fast.pairs, plain.pairs)
    np.testing.assert_allclose(fast.deformed_source.numpy(), plain.deformed_source.numpy(), atol=1e-6)
