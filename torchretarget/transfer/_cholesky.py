"""A sparse Cholesky factor whose symbolic analysis is computed once per sparsity pattern.

The correspondence solves six systems with one pattern (only the closest-point weights on the
diagonal change between rounds), and SuperLU (``splu``) redoes the ordering and the symbolic work
every time and factors ``L`` and ``U`` both. Here the pattern is analysed once: the fill-reducing
ordering of the first factorisation (SuperLU's minimum degree on ``A + A^T``, which it computes
anyway), the elimination tree and the column pointers of ``L``; each new set of values is then one
numeric up-looking factorisation (Davis, *Direct Methods for Sparse Linear Systems*, 2006,
``cs_chol``), compiled by numba. Solves take several right-hand sides at once (x, y and z).

:func:`available` is False where numba cannot load; callers then use ``splu``.
"""
from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

try:  # numba is a dependency, but keep the package importable where it cannot load
    import numba as _nb
except Exception:  # pragma: no cover - exercised only where numba is missing or broken
    _nb = None


def available() -> bool:
    """Whether the compiled factorisation can be used (numba imports)."""
    return _nb is not None


def _jit(fn):
    if _nb is None:
        return fn
    # fastmath: lets LLVM reorder the updates (round-off only; no NaN or inf reaches these loops)
    return _nb.njit(cache=True, nogil=True, error_model="numpy", fastmath=True)(fn)


@_jit
def _ereach(indptr, indices, k, parent, stack, mark):
    """Pattern of row ``k`` of ``L`` (Davis's ``cs_ereach``): ``stack[top:n]``, returns ``top``."""
    n = parent.shape[0]
    top = n
    mark[k] = k
    for p in range(indptr[k], indptr[k + 1]):
        i = indices[p]
        if i > k:
            continue
        length = 0
        while mark[i] != k:
            stack[length] = i
            length += 1
            mark[i] = k
            i = parent[i]
        while length > 0:
            top -= 1
            length -= 1
            stack[top] = stack[length]
    return top


@_jit
def _symbolic(indptr, indices, n):
    """Elimination tree and column pointers of ``L`` for the symmetric pattern (both triangles stored)."""
    parent = -np.ones(n, dtype=np.int64)
    ancestor = -np.ones(n, dtype=np.int64)
    for k in range(n):
        for p in range(indptr[k], indptr[k + 1]):
            i = indices[p]
            while i != -1 and i < k:  # path compression (cs_etree)
                nxt = ancestor[i]
                ancestor[i] = k
                if nxt == -1:
                    parent[i] = k
                i = nxt
    counts = np.ones(n, dtype=np.int64)  # the diagonal
    stack = np.empty(n, dtype=np.int64)
    mark = -np.ones(n, dtype=np.int64)
    for k in range(n):
        top = _ereach(indptr, indices, k, parent, stack, mark)
        for t in range(top, n):
            counts[stack[t]] += 1
    lp = np.zeros(n + 1, dtype=np.int64)
    for j in range(n):
        lp[j + 1] = lp[j] + counts[j]
    return parent, lp


@_jit
def _numeric(indptr, indices, data, parent, lp, li, lx):
    """Up-looking Cholesky (``cs_chol``); returns -1 on success, the column that is not positive, or
    ``n`` when the matrix's pattern is not the analysed one."""
    n = parent.shape[0]
    nxt = lp[:n].copy()
    x = np.zeros(n)
    stack = np.empty(n, dtype=np.int64)
    mark = -np.ones(n, dtype=np.int64)
    for k in range(n):
        top = _ereach(indptr, indices, k, parent, stack, mark)
        x[k] = 0.0
        for p in range(indptr[k], indptr[k + 1]):
            if indices[p] <= k:
                x[indices[p]] += data[p]
        d = x[k]
        x[k] = 0.0
        for t in range(top, n):
            i = stack[t]
            lki = x[i] / lx[lp[i]]
            x[i] = 0.0
            for p in range(lp[i] + 1, nxt[i]):
                x[li[p]] -= lx[p] * lki
            d -= lki * lki
            p = nxt[i]
            if p >= lp[i + 1]:
                return n  # more entries than the analysed pattern has: another pattern
            nxt[i] += 1
            li[p] = k
            lx[p] = lki
        if not d > 0.0:
            return k
        p = nxt[k]
        nxt[k] += 1
        li[p] = k
        lx[p] = math.sqrt(d)
    for j in range(n):
        if nxt[j] != lp[j + 1]:
            return n  # a pattern other than the analysed one: columns not filled as planned
    return -1


@_jit
def _solve(lp, li, lx, b):
    """``L L^T x = b`` in place for ``b`` of shape ``(n, K)``."""
    n = lp.shape[0] - 1
    m = b.shape[1]
    for j in range(n):
        for c in range(m):
            b[j, c] /= lx[lp[j]]
        for p in range(lp[j] + 1, lp[j + 1]):
            i = li[p]
            for c in range(m):
                b[i, c] -= lx[p] * b[j, c]
    for j in range(n - 1, -1, -1):
        for p in range(lp[j] + 1, lp[j + 1]):
            i = li[p]
            for c in range(m):
                b[j, c] -= lx[p] * b[i, c]
        for c in range(m):
            b[j, c] /= lx[lp[j]]


class SymbolicCholesky:
    """The analysis of one symmetric sparsity pattern for a given ordering: elimination tree, ``L``'s columns.

    Args:
        pattern: an ``(n, n)`` sparse matrix with the pattern of the matrices to factor (both
            triangles stored; its values are not used).
        perm: ``(n,)`` the ordering, ``perm[new] = old`` (e.g. from :func:`superlu_ordering`).
    """

    def __init__(self, pattern: sp.spmatrix, perm: np.ndarray):
        n = pattern.shape[0]
        self.shape = pattern.shape
        self.perm = np.ascontiguousarray(perm, dtype=np.int64)
        a = self._canonical(pattern)
        # the analysed pattern, and where each of its stored values goes in the permuted matrix
        tagged = sp.csr_matrix((np.arange(1, a.nnz + 1, dtype=np.float64), a.indices, a.indptr), shape=a.shape)
        c = sp.csc_matrix(tagged[self.perm][:, self.perm])
        self._indptr, self._indices = a.indptr.copy(), a.indices.copy()
        self._map = c.data.astype(np.int64) - 1
        self._c_indptr, self._c_indices = c.indptr.astype(np.int64), c.indices.astype(np.int64)
        self.parent, self.lp = _symbolic(self._c_indptr, self._c_indices, n)
        self.nnz = int(self.lp[-1])

    @staticmethod
    def _canonical(a: sp.spmatrix) -> sp.csr_matrix:
        a = sp.csr_matrix(a)
        if not a.has_canonical_format:  # one entry per position, sorted
            a = a.copy()
            a.sum_duplicates()
        return a

    def factor(self, matrix: sp.spmatrix) -> "NumericCholesky":
        """Factor a matrix of exactly the analysed pattern (same stored entries); raises ``ValueError`` if
        it has another pattern or is not SPD."""
        a = self._canonical(matrix)
        if a.shape != self.shape or a.nnz != len(self._map) or not np.array_equal(a.indptr, self._indptr) or \
                not np.array_equal(a.indices, self._indices):
            raise ValueError("the matrix's sparsity pattern is not the analysed one")
        li = np.empty(self.nnz, dtype=np.int64)
        lx = np.empty(self.nnz)
        bad = _numeric(self._c_indptr, self._c_indices, np.ascontiguousarray(a.data[self._map], dtype=np.float64),
                       self.parent, self.lp, li, lx)
        if bad == self.shape[0]:
            raise ValueError("the matrix's sparsity pattern is not the analysed one")
        if bad >= 0:
            raise ValueError(f"not positive definite (pivot {int(bad)} of {self.shape[0]})")
        return NumericCholesky(self, li, lx)


def superlu_ordering(lu) -> np.ndarray:
    """The symmetric ordering ``perm[new] = old`` of an ``splu`` factor made with ``SymmetricMode``
    and no pivoting (``perm_r == perm_c``; ``perm_c[old] = new``)."""
    perm = np.empty_like(lu.perm_c)
    perm[lu.perm_c] = np.arange(len(perm))
    return perm.astype(np.int64)


class NumericCholesky:
    """``P A P^T = L L^T`` for one set of values; :meth:`solve` takes ``(n,)`` or ``(n, K)``."""

    def __init__(self, symbolic: SymbolicCholesky, li: np.ndarray, lx: np.ndarray):
        self.symbolic, self._li, self._lx = symbolic, li, lx

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        rhs = np.asarray(rhs, dtype=np.float64)
        vec = rhs.ndim == 1
        p = self.symbolic.perm
        b = np.ascontiguousarray((rhs[:, None] if vec else rhs)[p])
        _solve(self.symbolic.lp, self._li, self._lx, b)
        out = np.empty_like(b)
        out[p] = b
        return out[:, 0] if vec else out
