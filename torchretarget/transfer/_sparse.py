"""Sparse factorisations shared by the correspondence and the transfer: factor once, solve many."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..core.errors import ConvergenceError


class SPDFactor:
    """A factor of a symmetric positive definite sparse matrix, ordered for symmetry.

    The numba supernodal Cholesky (:mod:`._cholesky`) on SuperLU's symmetric ordering (minimum
    degree on ``A + A^T``), or, where numba cannot load or the matrix is numerically not positive
    definite, ``splu`` with that ordering and no off-diagonal pivoting (Cholesky-like: the same
    answer on an SPD matrix).

    With ``analysis`` (from an earlier factor's :meth:`analysis`, a matrix of the same pattern) the
    ordering and symbolic work are reused and only the numeric factorisation runs (the
    correspondence's rounds); a matrix of another pattern then goes to ``splu``.
    """

    def __init__(self, matrix: sp.spmatrix, what: str = "system", analysis=None):
        from . import _cholesky
        self.shape = matrix.shape
        self._lu = self._chol = self._analysis = None
        self._what = what
        given = analysis is not None
        if not given and _cholesky.available():
            try:  # SuperLU's ordering alone, then the supernodal Cholesky: about 2x less time than splu
                analysis = _cholesky.SymbolicCholesky(matrix, _cholesky.fill_reducing_ordering(matrix))
            except (RuntimeError, ValueError):
                analysis = None
        if analysis is not None:
            try:
                self._chol = analysis.factor(matrix)
                self._analysis = analysis
                return
            except ValueError:  # another pattern, or numerically not SPD there: SuperLU decides
                pass
        try:
            self._lu = spla.splu(sp.csc_matrix(matrix), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                                 options={"SymmetricMode": True})
        except RuntimeError as exc:  # "Factor is exactly singular"
            raise ConvergenceError(f"{what}: the sparse system is singular ({exc}); some vertices are not "
                                   "constrained by any term") from None
        self._matrix = matrix

    def analysis(self):
        """The ordering and ``L``'s pattern of this factor, to factor later matrices of the same pattern
        with a numeric Cholesky alone (``SPDFactor(m, analysis=...)``); None where numba is missing."""
        from . import _cholesky
        if self._analysis is not None:
            return self._analysis
        if self._lu is None or not _cholesky.available():
            return None
        return _cholesky.SymbolicCholesky(self._matrix, _cholesky.superlu_ordering(self._lu))

    @property
    def cholesky(self):
        """The numba supernodal factor (:class:`._cholesky.NumericCholesky`), None where SuperLU factored."""
        return self._chol

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """Solve for one or several right-hand sides ``(N,)`` or ``(N, K)``."""
        rhs = np.ascontiguousarray(rhs, dtype=np.float64)
        out = self._chol.solve(rhs) if self._chol is not None else self._lu.solve(rhs)
        if not np.isfinite(out).all():
            raise ConvergenceError("sparse solve produced non-finite values; the system is ill-conditioned")
        return out


def selector(rows: np.ndarray, n_cols: int, block: int = 1) -> sp.csr_matrix:
    """A 0/1 matrix picking ``block`` consecutive rows ``block*r .. block*r+block-1`` for each ``r``."""
    rows = np.asarray(rows, dtype=np.int64)
    idx = (block * rows[:, None] + np.arange(block)[None, :]).ravel()
    return sp.csr_matrix((np.ones(idx.size), (np.arange(idx.size), idx)), shape=(idx.size, n_cols))
