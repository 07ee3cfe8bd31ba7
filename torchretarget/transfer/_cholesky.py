"""A supernodal sparse Cholesky factor whose symbolic analysis is computed once per sparsity pattern.

The correspondence solves six systems with one pattern (only the closest-point weights on the
diagonal change between rounds), and SuperLU (``splu``) redoes the ordering and the symbolic work
every time and factors ``L`` and ``U`` both. Here the pattern is analysed once: SuperLU's
fill-reducing ordering (minimum degree on ``A + A^T``, :func:`fill_reducing_ordering`, without its
factorisation), the elimination tree, ``L``'s pattern (Davis, *Direct Methods for Sparse Linear
Systems*, 2006, ``cs_etree``/``cs_ereach``), its supernodes and the map of their updates; each new
set of values is then one numeric right-looking supernodal factorisation (dense panels), compiled by
numba. Solves take several right-hand sides at once (x, y and z).

:func:`available` is False where numba cannot load; callers then use ``splu``.
"""
from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

from ..core.jit import available, njit  # noqa: F401 (available: callers ask this module)

# fastmath: lets LLVM reorder the updates (round-off only; no NaN or inf reaches these loops)
_jit = njit(fastmath=True)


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
def _pattern(indptr, indices, parent, lp):
    """Row indices of ``L``'s columns (ascending, the diagonal first), from the row patterns (``cs_ereach``)."""
    n = parent.shape[0]
    li = np.empty(lp[n], dtype=np.int64)
    nxt = lp[:n].copy()
    stack = np.empty(n, dtype=np.int64)
    mark = -np.ones(n, dtype=np.int64)
    for k in range(n):
        top = _ereach(indptr, indices, k, parent, stack, mark)
        for t in range(top, n):
            i = stack[t]
            li[nxt[i]] = k
            nxt[i] += 1
        li[nxt[k]] = k
        nxt[k] += 1
    return li


@_jit
def _supernodes(parent, lp, li, indptr, indices):
    """Columns ``j, j+1`` share a supernode when ``j+1`` is ``j``'s parent and their patterns agree below it.

    Returns ``(start (S+1,), of (n,) supernode of each column, offset (S+1,) of each dense block,
    amap (nnz,) where each stored entry of the matrix goes in the blocks, -1 above the diagonal)``.
    A supernode's block is column-major, ``h x w``: its rows are ``li[lp[f]:lp[f+1]]`` of its first column.
    """
    n = parent.shape[0]
    start = np.empty(n + 1, dtype=np.int64)
    ns = 0
    for j in range(n):
        if j == 0 or not (parent[j - 1] == j and lp[j] - lp[j - 1] == lp[j + 1] - lp[j] + 1):
            start[ns] = j
            ns += 1
    start[ns] = n
    start = start[:ns + 1].copy()
    of = np.empty(n, dtype=np.int64)
    offset = np.zeros(ns + 1, dtype=np.int64)
    for s in range(ns):
        f, l = start[s], start[s + 1]
        of[f:l] = s
        offset[s + 1] = offset[s] + (lp[f + 1] - lp[f]) * (l - f)
    amap = -np.ones(indices.shape[0], dtype=np.int64)
    pos = np.zeros(n, dtype=np.int64)
    for s in range(ns):
        f, l = start[s], start[s + 1]
        h = lp[f + 1] - lp[f]
        for r in range(h):
            pos[li[lp[f] + r]] = r
        for j in range(f, l):
            for p in range(indptr[j], indptr[j + 1]):
                i = indices[p]
                if i >= j:
                    amap[p] = offset[s] + (j - f) * h + pos[i]
    return start, of, offset, amap


@_jit
def _groups(start, of, lp, li):
    """The updates of the supernodal factorisation, found once per pattern: for each supernode ``s`` the runs
    of its rows below its own columns that are the columns of one later supernode ``t`` (``gs[s]:gs[s+1]``
    index ``(t, a, b)``: rows ``a..b-1`` of ``s`` are columns of ``t``), and where rows ``a..h-1`` of ``s``
    sit in ``t``'s rows (``rel[rp[g]:rp[g+1]]``)."""
    ns = start.shape[0] - 1
    ng = 0
    nrel = 0
    for s in range(ns):  # count first
        f, w = start[s], start[s + 1] - start[s]
        h = lp[f + 1] - lp[f]
        a = w
        while a < h:
            lt = start[of[li[lp[f] + a]] + 1]
            b = a
            while b < h and li[lp[f] + b] < lt:
                b += 1
            ng += 1
            nrel += h - a
            a = b
    gs = np.zeros(ns + 1, dtype=np.int64)
    gt = np.empty(ng, dtype=np.int64)
    ga = np.empty(ng, dtype=np.int64)
    gb = np.empty(ng, dtype=np.int64)
    rp = np.zeros(ng + 1, dtype=np.int64)
    rel = np.empty(nrel, dtype=np.int64)
    g = 0
    for s in range(ns):
        f, w = start[s], start[s + 1] - start[s]
        h = lp[f + 1] - lp[f]
        r0 = lp[f]
        a = w
        while a < h:
            t = of[li[r0 + a]]
            ft, lt = start[t], start[t + 1]
            rt = lp[ft]
            q = li[r0 + a] - ft  # the target's own columns come first among its rows
            b = a
            for i in range(a, h):  # rows of s from a on are a subset of t's rows (both ascending)
                row = li[r0 + i]
                while li[rt + q] != row:
                    q += 1
                rel[rp[g] + i - a] = q
                if row < lt:
                    b = i + 1
            gt[g], ga[g], gb[g] = t, a, b
            rp[g + 1] = rp[g] + h - a
            g += 1
            a = b
        gs[s + 1] = g
    return gs, gt, ga, gb, rp, rel


@_jit
def _scatter(x, column, rel, rg, lo, hi, update):
    """Subtract ``update[lo:hi]`` (rows of a source supernode) from one column of the target's block
    (``x[column:]``, rows at ``rel[rg + i]``; the row of the target column itself maps to its column)."""
    for i in range(lo, hi):
        x[column + rel[rg + i]] -= update[i]


@_jit
def _numeric_super(data, amap, start, offset, lp, gs, gt, ga, gb, rp, rel, x):
    """Right-looking supernodal Cholesky into the dense blocks ``x``; -1 on success, else the column that is
    not positive. Each supernode is factored as a dense panel, then its outer product is scattered into
    the supernodes its rows belong to (:func:`_groups`), four target columns at a time (dense products,
    then one scatter per column); wide panels (8 columns or more) are copied row-major first, so those
    products are dot products along contiguous rows."""
    x[:] = 0.0
    for p in range(data.shape[0]):
        if amap[p] >= 0:
            x[amap[p]] += data[p]
    ns = start.shape[0] - 1
    t0, t1, t2, t3 = np.empty(start[ns]), np.empty(start[ns]), np.empty(start[ns]), np.empty(start[ns])
    for s in range(ns):
        f, w = start[s], start[s + 1] - start[s]
        h = lp[f + 1] - lp[f]
        o = offset[s]
        for c in range(w):  # the dense panel
            d = x[o + c * h + c]
            if not d > 0.0:
                return f + c
            d = math.sqrt(d)
            x[o + c * h + c] = d
            for r in range(c + 1, h):
                x[o + c * h + r] /= d
            for c2 in range(c + 1, w):
                v = x[o + c * h + c2]
                for r in range(c2, h):
                    x[o + c2 * h + r] -= x[o + c * h + r] * v
        if w >= 8:  # a row-major copy of a wide panel: the updates' dot products run along contiguous rows
            pt = np.empty((h, w))
            for k in range(w):
                for i in range(h):
                    pt[i, k] = x[o + k * h + i]
        else:
            pt = np.empty((1, 1))
        for g in range(gs[s], gs[s + 1]):
            t, a, b = gt[g], ga[g], gb[g]
            ft = start[t]
            ht = lp[ft + 1] - lp[ft]
            ot = offset[t]
            rg = rp[g] - a
            j = a
            if w >= 8:  # wide supernodes: dot products along the panel's rows, four target columns at once
                while j + 4 <= b:
                    for i in range(j, h):
                        s0 = 0.0
                        s1 = 0.0
                        s2 = 0.0
                        s3 = 0.0
                        for k in range(w):
                            xi = pt[i, k]
                            s0 += xi * pt[j, k]
                            s1 += xi * pt[j + 1, k]
                            s2 += xi * pt[j + 2, k]
                            s3 += xi * pt[j + 3, k]
                        t0[i] = s0
                        t1[i] = s1
                        t2[i] = s2
                        t3[i] = s3
                    for c, tt in ((0, t0), (1, t1), (2, t2), (3, t3)):
                        _scatter(x, ot + rel[rg + j + c] * ht, rel, rg, j + c, h, tt)
                    j += 4
            while j + 4 <= b:  # four target columns at once: each row of the panel read once for four
                for i in range(j, h):
                    t0[i] = 0.0
                    t1[i] = 0.0
                    t2[i] = 0.0
                    t3[i] = 0.0
                for k in range(w):
                    base = o + k * h
                    v0, v1, v2, v3 = x[base + j], x[base + j + 1], x[base + j + 2], x[base + j + 3]
                    for i in range(j, h):
                        xi = x[base + i]
                        t0[i] += xi * v0
                        t1[i] += xi * v1
                        t2[i] += xi * v2
                        t3[i] += xi * v3
                for c, tt in ((0, t0), (1, t1), (2, t2), (3, t3)):
                    _scatter(x, ot + rel[rg + j + c] * ht, rel, rg, j + c, h, tt)
                j += 4
            while j < b:
                for i in range(j, h):
                    t0[i] = 0.0
                for k in range(w):
                    base = o + k * h
                    v = x[base + j]
                    for i in range(j, h):
                        t0[i] += x[base + i] * v
                _scatter(x, ot + rel[rg + j] * ht, rel, rg, j, h, t0)
                j += 1
    return -1


@_jit
def _solve_super(start, offset, lp, li, x, b):
    """``L L^T y = b`` in place for ``b`` of shape ``(n, K)``, ``L`` in supernodal blocks."""
    ns = start.shape[0] - 1
    m = b.shape[1]
    for s in range(ns):
        f, w = start[s], start[s + 1] - start[s]
        h = lp[f + 1] - lp[f]
        o, r0 = offset[s], lp[f]
        for c in range(w):
            j = f + c
            d = x[o + c * h + c]
            for e in range(m):
                b[j, e] /= d
            for r in range(c + 1, h):
                i = li[r0 + r]
                v = x[o + c * h + r]
                for e in range(m):
                    b[i, e] -= v * b[j, e]
    for s in range(ns - 1, -1, -1):
        f, w = start[s], start[s + 1] - start[s]
        h = lp[f + 1] - lp[f]
        o, r0 = offset[s], lp[f]
        for c in range(w - 1, -1, -1):
            j = f + c
            for r in range(c + 1, h):
                i = li[r0 + r]
                v = x[o + c * h + r]
                for e in range(m):
                    b[j, e] -= v * b[i, e]
            d = x[o + c * h + c]
            for e in range(m):
                b[j, e] /= d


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
        self._li = _pattern(self._c_indptr, self._c_indices, self.parent, self.lp)
        self._start, of, self._offset, self._amap = _supernodes(self.parent, self.lp, self._li,
                                                                self._c_indptr, self._c_indices)
        self._groups = _groups(self._start, of, self.lp, self._li)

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
        x = np.empty(int(self._offset[-1]))
        bad = _numeric_super(np.ascontiguousarray(a.data[self._map], dtype=np.float64), self._amap, self._start,
                             self._offset, self.lp, *self._groups, x)
        if bad >= 0:
            raise ValueError(f"not positive definite (pivot {int(bad)} of {self.shape[0]})")
        return NumericCholesky(self, x)


def fill_reducing_ordering(matrix: sp.spmatrix) -> np.ndarray:
    """SuperLU's symmetric minimum-degree ordering ``perm[new] = old`` of a symmetric matrix, without its
    factorisation: an incomplete LU that drops everything orders the columns as ``splu`` does (the same
    ``get_perm_c`` and postorder) in about half its time. Raises ``RuntimeError`` where SuperLU fails."""
    import scipy.sparse.linalg as spla
    ilu = spla.spilu(sp.csc_matrix(matrix), drop_tol=1e300, fill_factor=1.0, permc_spec="MMD_AT_PLUS_A",
                     diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    return superlu_ordering(ilu)


def superlu_ordering(lu) -> np.ndarray:
    """The symmetric ordering ``perm[new] = old`` of an ``splu`` factor made with ``SymmetricMode``
    and no pivoting (``perm_r == perm_c``; ``perm_c[old] = new``)."""
    perm = np.empty_like(lu.perm_c)
    perm[lu.perm_c] = np.arange(len(perm))
    return perm.astype(np.int64)


class NumericCholesky:
    """``P A P^T = L L^T`` for one set of values; :meth:`solve` takes ``(n,)`` or ``(n, K)``."""

    def __init__(self, symbolic: SymbolicCholesky, blocks: np.ndarray):
        self.symbolic, self._blocks = symbolic, blocks

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        rhs = np.asarray(rhs, dtype=np.float64)
        vec = rhs.ndim == 1
        p = self.symbolic.perm
        b = np.ascontiguousarray((rhs[:, None] if vec else rhs)[p])
        sym = self.symbolic
        _solve_super(sym._start, sym._offset, sym.lp, sym._li, self._blocks, b)
        out = np.empty_like(b)
        out[p] = b
        return out[:, 0] if vec else out

    @property
    def perm(self) -> np.ndarray:
        """The factor's ordering, ``perm[new] = old``."""
        return self.symbolic.perm

    def solve_ordered(self, b: np.ndarray) -> None:
        """``A y = b`` in place for ``b (n, K)`` float64, C-contiguous, whose rows are already in the factor's
        ordering (row ``i`` holds original row ``perm[i]``): a caller that keeps its data in that order
        skips :meth:`solve`'s two permutation copies (ARAP's refinement: they cost more than the solve)."""
        sym = self.symbolic
        _solve_super(sym._start, sym._offset, sym.lp, sym._li, self._blocks, b)
