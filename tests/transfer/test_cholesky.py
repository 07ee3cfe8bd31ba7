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


def grid_spd(n=24, seed=0):
    """A 2D grid Laplacian with a random positive diagonal: minimum degree leaves wide supernodes (separators)."""
    rng = np.random.default_rng(seed)
    lap1 = sp.diags([-np.ones(n - 1), 2 * np.ones(n), -np.ones(n - 1)], [-1, 0, 1])
    eye = sp.identity(n)
    return (sp.kron(lap1, eye) + sp.kron(eye, lap1) + sp.diags(rng.uniform(0.01, 1.0, n * n))).tocsr()


def test_supernodal_factor_with_wide_supernodes_matches_dense():
    a = grid_spd()
    perm = _cholesky.fill_reducing_ordering(a)
    sym = _cholesky.SymbolicCholesky(a, perm)
    widths = np.diff(sym._start)
    assert widths.max() >= 8  # the four-column updates and the dense panels both run
    rng = np.random.default_rng(2)
    b = rng.standard_normal((a.shape[0], 3))
    np.testing.assert_allclose(sym.factor(a).solve(b), np.linalg.solve(a.toarray(), b), rtol=1e-9, atol=1e-12)
    # L itself, rebuilt from the dense blocks, against numpy's Cholesky of the permuted matrix
    f = sym.factor(a)
    n = a.shape[0]
    low = np.zeros((n, n))
    for s in range(len(sym._start) - 1):
        first, last = sym._start[s], sym._start[s + 1]
        rows = sym._li[sym.lp[first]:sym.lp[first + 1]]
        block = f._blocks[sym._offset[s]:sym._offset[s + 1]].reshape(last - first, len(rows)).T
        for c in range(last - first):
            low[rows[c:], first + c] = block[c:, c]
    ap = a.toarray()[np.ix_(perm, perm)]
    np.testing.assert_allclose(low, np.linalg.cholesky(ap), atol=1e-10)


def test_ordering_without_factorisation_is_superlus():
    import scipy.sparse.linalg as spla
    a = grid_spd(12)
    lu = spla.splu(sp.csc_matrix(a), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                   options={"SymmetricMode": True})
    np.testing.assert_array_equal(_cholesky.fill_reducing_ordering(a), _cholesky.superlu_ordering(lu))


def test_first_factor_runs_the_compiled_cholesky_and_refuses_what_is_not_spd():
    a = grid_spd(10)
    f = SPDFactor(a, "test")
    assert f._chol is not None and f.analysis() is f._analysis  # no splu: ordering alone, then Cholesky
    b = np.arange(a.shape[0], dtype=float)
    np.testing.assert_allclose(f.solve(b), np.linalg.solve(a.toarray(), b), rtol=1e-9)
    indefinite = (a - 3.0 * sp.identity(a.shape[0])).tocsr()
    with pytest.raises(ValueError, match="positive definite"):
        f.analysis().factor(indefinite)
    g = SPDFactor(indefinite, "test")  # SuperLU's LU takes over
    assert g._chol is None
    np.testing.assert_allclose(g.solve(b), np.linalg.solve(indefinite.toarray(), b), rtol=1e-8)
