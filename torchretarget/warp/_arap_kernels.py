"""Compiled CPU kernels (numba) of the ARAP refinement's iterations (:mod:`.arap`).

Every array is ``(rows, columns)`` with one column per frame and coordinate (``[x | y]``, or the
per-frame vectors ``(2V, B)`` of the Anderson acceleration), and every kernel loops over the columns
innermost, so LLVM vectorises across frames. They replace scipy's scalar sparse products and their
temporaries (the local step), ``np.einsum`` (Anderson's bookkeeping) and a thin BLAS product whose
threads busy-wait on a shared machine (the handles' correction); single-threaded and GIL-free.
:class:`~.arap.ARAPDeformer` keeps its numpy path (sparse products, einsum) where numba cannot load,
and the tests check that both agree.
"""
from __future__ import annotations

import math
import threading

import numpy as np

from ..core.jit import available, njit  # noqa: F401 (available: callers ask this module)

# fastmath: lets LLVM reorder the sums across frames (round-off only; no NaN or inf reaches these loops)
_jit = njit(fastmath=True)


@_jit
def local_pass(X, faces, corner, we, with_rhs, rhs, d2, nrm, b0, b1):
    """The local step and the global step's right-hand side, in one pass over the triangles.

    For ``X (V, 2B)``: every triangle's best rotation (``(c, s) = sum_e w_e (d.e, e x d)`` normalised:
    the 2 x 2 polar decomposition), ``d2 (B,)`` = ``sum_e w_e |d|^2`` and ``nrm (B,)`` =
    ``sum_t |(c, s)|`` (the energy is ``d2 + sum w |e|^2 - 2 nrm``) and, with ``with_rhs``,
    ``rhs (V, 2B)`` = ``D^T W f`` for the rotated rest edges ``f = R e``. ``d`` is the current edge
    ``v_j - v_i`` from corner ``n`` to ``n + 1`` of each face, ``e`` its rest edge, ``we`` its weight
    (``3 t + n``). Both sums are linear in the corners: with ``a_n = w_{n-1} e_{n-1} - w_n e_n``
    (``corner (T, 3, 2)``), ``c + i s = sum_n conj(a_n) z_n`` and corner ``n`` receives ``R a_n``, so each
    triangle and frame reads its three corners once and writes them once. Only frames ``b0 <= b < b1``
    (columns ``b`` and ``B + b``): threads share the frames.
    """
    B = np.uint64(X.shape[1] // 2)
    b0, b1 = np.uint64(b0), np.uint64(b1)  # unsigned indices: no negative-index wraparound, so the loops vectorise
    cos = np.empty(X.shape[1] // 2)
    sin = np.empty(X.shape[1] // 2)
    for b in range(b0, b1):
        d2[b] = 0.0
        nrm[b] = 0.0
    if with_rhs:
        for v in range(rhs.shape[0]):
            for b in range(b0, b1):
                rhs[v, b] = 0.0
                rhs[v, B + b] = 0.0
    for t in range(faces.shape[0]):
        i0, i1, i2 = faces[t, 0], faces[t, 1], faces[t, 2]
        a0x, a0y, a1x, a1y, a2x, a2y = (corner[t, 0, 0], corner[t, 0, 1], corner[t, 1, 0], corner[t, 1, 1],
                                        corner[t, 2, 0], corner[t, 2, 1])
        w0, w1, w2 = we[3 * t], we[3 * t + 1], we[3 * t + 2]
        for b in range(b0, b1):
            x0, x1, x2 = X[i0, b], X[i1, b], X[i2, b]
            y0, y1, y2 = X[i0, B + b], X[i1, B + b], X[i2, B + b]
            c = a0x * x0 + a0y * y0 + a1x * x1 + a1y * y1 + a2x * x2 + a2y * y2
            s = a0x * y0 - a0y * x0 + a1x * y1 - a1y * x1 + a2x * y2 - a2y * x2
            ex0, ey0, ex1, ey1, ex2, ey2 = x1 - x0, y1 - y0, x2 - x1, y2 - y1, x0 - x2, y0 - y2
            d2[b] += w0 * (ex0 * ex0 + ey0 * ey0) + w1 * (ex1 * ex1 + ey1 * ey1) + w2 * (ex2 * ex2 + ey2 * ey2)
            r = math.sqrt(c * c + s * s)
            nrm[b] += r
            ok = r > 0.0
            inv = 1.0 / r if ok else 0.0
            cos[b] = c * inv if ok else 1.0  # a collapsed triangle keeps its rest angle
            sin[b] = s * inv
        if with_rhs:  # a second loop: the scatter's stores would keep the first from vectorising
            for b in range(b0, b1):
                co, si = cos[b], sin[b]
                rhs[i0, b] += co * a0x - si * a0y
                rhs[i0, B + b] += si * a0x + co * a0y
                rhs[i1, b] += co * a1x - si * a1y
                rhs[i1, B + b] += si * a1x + co * a1y
                rhs[i2, b] += co * a2x - si * a2y
                rhs[i2, B + b] += si * a2x + co * a2y


@_jit
def sub_product(x, Q, r, b0, b1):
    """``x[:, b0:b1] -= Q @ r[:, b0:b1]`` in place, ``Q (V, K)`` thin (the handles' correction), ``r (K, m)``."""
    b0, b1 = np.uint64(b0), np.uint64(b1)
    for v in range(x.shape[0]):
        for k in range(Q.shape[1]):
            q = Q[v, k]
            for b in range(b0, b1):
                x[v, b] -= q * r[k, b]


@_jit
def anderson_update(gn, xn, g, f, dG, dF, slot, used, fn, out, sq, b0, b1):
    """Anderson's bookkeeping after a global step, in one pass over the rows, for ``b0 <= b < b1``:
    ``fn = gn - xn`` (the new residual), ``dG[slot] = gn - g``, ``dF[slot] = fn - f``, ``out[b, i] =
    dF[i, :, b] . fn[:, b]`` for ``i < used`` (the least-squares right-hand side; the Gram row is its
    difference with the previous one) and ``sq[b] = |dF[slot, :, b]|^2``. ``gn, xn, g, f, fn (n, B)``,
    ``dG, dF (m, n, B)``, ``out (B, >= used)``."""
    b0, b1 = np.uint64(b0), np.uint64(b1)
    slot = np.uint64(slot)
    acc = np.empty(gn.shape[1])
    for b in range(b0, b1):
        acc[b] = 0.0
    for v in range(gn.shape[0]):
        for b in range(b0, b1):
            r = gn[v, b] - xn[v, b]
            fn[v, b] = r
            dG[slot, v, b] = gn[v, b] - g[v, b]
            d = r - f[v, b]
            dF[slot, v, b] = d
            acc[b] += d * d
    for b in range(b0, b1):
        sq[b] = acc[b]
    for i in range(used):  # one loop per ring entry: a single accumulator row keeps it vectorised
        for b in range(b0, b1):
            acc[b] = 0.0
        for v in range(gn.shape[0]):
            for b in range(b0, b1):
                acc[b] += dF[i, v, b] * fn[v, b]
        for b in range(b0, b1):
            out[b, i] = acc[b]


@_jit
def combine(g, D, used, gamma, out, b0, b1):
    """``out[:, b] = g[:, b] - sum_{i < used} gamma[i, b] D[i, :, b]`` for ``b0 <= b < b1`` (Anderson's
    extrapolation; ``gamma (m, B)``: frames contiguous, as every other operand)."""
    b0, b1 = np.uint64(b0), np.uint64(b1)
    for v in range(g.shape[0]):
        for b in range(b0, b1):
            out[v, b] = g[v, b]
        for i in range(used):
            for b in range(b0, b1):
                out[v, b] -= gamma[i, b] * D[i, v, b]


@_jit
def count_flips(X, faces, sign, out, b0, b1):
    """``out[b]``: triangles whose signed area in ``X (V, 2B)`` is not of the rest sign (``sign (T,)``), inverted or
    collapsed, for ``b0 <= b < b1``."""
    B = np.uint64(X.shape[1] // 2)
    b0, b1 = np.uint64(b0), np.uint64(b1)
    for b in range(b0, b1):
        out[b] = 0
    for t in range(faces.shape[0]):
        i0, i1, i2, sg = faces[t, 0], faces[t, 1], faces[t, 2], sign[t]
        for b in range(b0, b1):
            ax, ay = X[i0, b], X[i0, B + b]
            det = (X[i1, b] - ax) * (X[i2, B + b] - ay) - (X[i2, b] - ax) * (X[i1, B + b] - ay)
            out[b] += 1 if det * sg <= 0.0 else 0


_POOL = None  # the worker threads (created on first use)
_SERIAL = threading.local()  # .on inside a part of run_parts: its kernels run on the calling thread alone


def split_count(n_columns: int) -> int:
    """Threads :func:`run_split` uses for ``n_columns``: ``torch.get_num_threads()`` (so ``run.threads``
    applies), ranges of at least 8 columns; 1 inside :func:`run_parts`."""
    import torch
    if getattr(_SERIAL, "on", False):
        return 1
    return max(1, min(torch.get_num_threads(), n_columns // 8))


def run_parts(fn, n_columns: int) -> None:
    """``fn(b0, b1)`` over ``[0, n_columns)`` cut into one range per thread, every kernel that ``fn`` calls
    through :func:`run_split` serial on its thread: one hand-off per call instead of one per kernel
    (a refinement runs about 60 kernels; handing each off cost more than the second core gained)."""
    def part(b0: int, b1: int) -> None:
        old, _SERIAL.on = getattr(_SERIAL, "on", False), True
        try:
            fn(b0, b1)
        finally:
            _SERIAL.on = old
    run_split(part, n_columns)


def run_split(kernel, n_columns: int, *args) -> None:
    """``kernel(*args, b0, b1)`` over ``[0, n_columns)`` cut into one range per thread (:func:`split_count`), the
    kernels releasing the GIL."""
    global _POOL
    n = split_count(n_columns)
    if n == 1:
        kernel(*args, 0, n_columns)
        return
    if _POOL is None or _POOL._max_workers < n:
        # its own pool, not core.threads' shared one: a solve called from a shared-pool task must not wait on it
        from concurrent.futures import ThreadPoolExecutor
        if _POOL is not None:
            _POOL.shutdown(wait=False)  # more threads were asked for (run.threads): the smaller pool goes
        _POOL = ThreadPoolExecutor(n, thread_name_prefix="arap")
    cuts = [n_columns * k // n for k in range(n + 1)]
    jobs = [_POOL.submit(kernel, *args, cuts[k], cuts[k + 1]) for k in range(1, n)]
    try:
        kernel(*args, cuts[0], cuts[1])  # this thread takes the first range
    finally:
        # every job ends before this returns or raises: none writes the outputs after the caller has them
        from concurrent.futures import wait
        wait(jobs)
    for job in jobs:
        job.result()
