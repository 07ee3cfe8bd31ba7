"""numba where it loads: one import and one set of compile options for every compiled kernel (match/,
contour/, render/, warp/, transfer/).

numba is a dependency, but the package stays importable where it cannot load (a platform without a
wheel, a broken LLVM): :func:`available` is then False and each caller takes its numpy or torch path.
"""
from __future__ import annotations

try:
    import numba as _numba
except Exception:  # pragma: no cover - exercised only where numba is missing or broken
    _numba = None

__all__ = ["available", "njit"]


def available() -> bool:
    """Whether compiled kernels can be used (numba imports)."""
    return _numba is not None


def njit(fn=None, *, fastmath=False):
    """numba's ``njit`` with the package's options: cached on disk (compiled once per machine), the GIL
    released (kernels run in torch's threads), numpy's float semantics (no exceptions on 1/0).

    ``fastmath`` as numba takes it: ``False`` (bit-reproducible: the render kernels must equal the torch
    path), ``{"reassoc"}`` (a reduction may be reordered so it vectorises) or ``True``. Without numba the
    function itself is returned. Use as ``@njit`` or ``@njit(fastmath=...)``.
    """
    if fn is None:
        return lambda f: njit(f, fastmath=fastmath)
    if _numba is None:
        return fn
    return _numba.njit(cache=True, nogil=True, error_model="numpy", fastmath=fastmath)(fn)
