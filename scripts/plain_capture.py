"""The cartoon paper's capture with nothing added, in plain numpy/scipy: the harness's reference.

A chain of consecutive frame pairs: outer contour (marching squares, 150 points by arc length),
shape contexts with 5 radial x 12 angular log-polar bins (radii 0.125..2 of the mean pairwise
distance), chi-square costs, the Hungarian assignment with dummy points at cost 0.25, a thin-plate
spline with its regulariser constant at the mean squared point distance, three match-warp rounds
(Belongie et al. 2002); the key-points ride on the TPS from frame to frame. No anchor, no locality
term, no clean-up. Nothing here comes from torchretarget, so the evaluation does not grade the
package's matching and TPS code against itself.

Used by scripts/eval_capture.py and tests/track/test_drawn_clips.py (loaded by path).
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment
from skimage import measure

N_POINTS = 150
N_RADIAL, N_ANGULAR, R_INNER, R_OUTER = 5, 12, 0.125, 2.0
OUTLIER_COST = 0.25
ROUNDS = 3


def contour(mask: np.ndarray, n: int = N_POINTS) -> np.ndarray:
    """``(n, 2)`` (x, y) points equally spaced along the longest closed boundary of ``mask``."""
    padded = np.pad(mask.astype(np.float64), 1)
    loops = [c for c in measure.find_contours(padded, 0.5) if len(c) > 3]
    c = max(loops, key=len)[:, ::-1] - 1.0  # (x, y)
    closed = np.vstack([c, c[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.arange(n) * cum[-1] / n
    return np.stack([np.interp(t, cum, closed[:, 0]), np.interp(t, cum, closed[:, 1])], 1)


def shape_contexts(p: np.ndarray) -> np.ndarray:
    """``(N, R*A)`` normalised log-polar histograms of the other points, relative to each point."""
    d = p[None, :, :] - p[:, None, :]  # d[i, j] = p_j - p_i
    r = np.linalg.norm(d, axis=-1)
    n = len(p)
    r = r / (r.sum() / (n * (n - 1)))
    edges = np.logspace(np.log10(R_INNER), np.log10(R_OUTER), N_RADIAL + 1)
    rbin = np.searchsorted(edges, r, side="right") - 1  # -1 inside r_inner, N_RADIAL beyond r_outer
    theta = np.arctan2(d[..., 1], d[..., 0]) % (2 * np.pi)
    abin = np.minimum((theta / (2 * np.pi) * N_ANGULAR).astype(int), N_ANGULAR - 1)
    ok = (rbin >= 0) & (rbin < N_RADIAL) & ~np.eye(n, dtype=bool)
    h = np.zeros((n, N_RADIAL * N_ANGULAR))
    rows = np.repeat(np.arange(n)[:, None], n, 1)
    np.add.at(h, (rows[ok], (rbin * N_ANGULAR + abin)[ok]), 1.0)
    return h / np.maximum(h.sum(1, keepdims=True), 1e-12)


def chi2(g: np.ndarray, h: np.ndarray) -> np.ndarray:
    num = (g[:, None, :] - h[None, :, :]) ** 2
    den = g[:, None, :] + h[None, :, :]
    return 0.5 * np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0).sum(-1)


def _u(r2: np.ndarray) -> np.ndarray:
    return np.where(r2 > 0, r2 * np.log(np.where(r2 > 0, r2, 1.0)), 0.0)


def fit_tps(src: np.ndarray, dst: np.ndarray, lam: float):
    """Regularised TPS ``src -> dst``: returns a function mapping (P, 2) points."""
    n = len(src)
    k = _u(((src[:, None] - src[None]) ** 2).sum(-1)) + lam * np.eye(n)
    p = np.hstack([np.ones((n, 1)), src])
    a = np.zeros((n + 3, n + 3))
    a[:n, :n], a[:n, n:], a[n:, :n] = k, p, p.T
    b = np.vstack([dst, np.zeros((3, 2))])
    coef = np.linalg.solve(a, b)
    w, aff = coef[:n], coef[n:]

    def apply(x: np.ndarray) -> np.ndarray:
        return _u(((x[:, None] - src[None]) ** 2).sum(-1)) @ w + np.hstack([np.ones((len(x), 1)), x]) @ aff

    return apply


def match_pair(src: np.ndarray, dst: np.ndarray):
    """Three rounds of match and TPS from contour ``src`` to ``dst``; the last round's TPS."""
    n = len(src)
    h_dst = shape_contexts(dst)
    r = np.linalg.norm(src[:, None] - src[None], axis=-1)
    lam = float((r ** 2).sum() / (n * (n - 1)))  # the mean squared point distance, kept constant
    warped, tps = src, None
    for _ in range(ROUNDS):
        c = chi2(shape_contexts(warped), h_dst)
        m = len(dst)
        big = np.full((n + m, n + m), OUTLIER_COST)
        big[:n, :m] = c
        big[n:, m:] = 0.0
        rows, cols = linear_sum_assignment(big)
        keep = (rows < n) & (cols < m)
        if keep.sum() < 3:
            break
        tps = fit_tps(src[rows[keep]], dst[cols[keep]], lam)
        warped = tps(src)
    return tps if tps is not None else (lambda x: x)


def plain_track(masks: np.ndarray, keypoints: np.ndarray) -> np.ndarray:
    """Key-points ``(F, K, 2)`` carried along the chain of consecutive matches from frame 0's ``(K, 2)``."""
    masks = np.asarray(masks, dtype=bool)
    out = np.empty((len(masks),) + np.shape(keypoints))
    out[0] = keypoints
    prev = contour(masks[0])
    for f in range(1, len(masks)):
        cur = contour(masks[f])
        out[f] = match_pair(prev, cur)(out[f - 1])
        prev = cur
    return out
