"""A compiled tracer of a silhouette's outer boundary: ``skimage.measure.find_contours``' outer loop, fast.

``find_contours`` (level 0.5 on a 0/1 mask) puts a vertex at the midpoint of every pair of
4-adjacent foreground and background pixel centres and joins them cell by cell; its assembly of
those segments runs in Python and cost about 5 ms a frame on 524 x 332 masks, more than the shape
matching. Walking the boundary's pixel edges ("cracks") with the foreground on the left gives the
same vertices in order, one per crack, in time proportional to the perimeter. At a saddle (two
foreground pixels touching at a corner only) the walk keeps them apart, as ``find_contours``'
default ``fully_connected='low'`` does: foreground is 4-connected.
"""
from __future__ import annotations

import numpy as np

from ..core.jit import available, njit

__all__ = ["available", "single_component", "trace_outer"]

# directions E, S, W, N as (d_row, d_col); turning left is d - 1, right d + 1 (mod 4), y down
_DR = np.array([0, 1, 0, -1], dtype=np.int64)
_DC = np.array([1, 0, -1, 0], dtype=np.int64)


@njit
def _trace(fg, r0, c0, dr, dc, out, seen):
    """Trace the boundary through pixel (r0, c0), the top-most then left-most pixel of its component.

    ``fg``: uint8 ``(H, W)`` padded by one background pixel. Writes the crack midpoints as (x, y) into
    ``out`` and returns ``(n_vertices, n_boundary_pixels)``; ``(-1, 0)`` when ``out`` is too short.
    """
    # corner (i, j) is the top-left corner of pixel (i, j); start on the top edge of (r0, c0), heading
    # west from its top-right corner: the pixel on the left (south) is foreground
    i, j, d = r0, c0 + 1, 2
    i_s, j_s, d_s = i, j, d
    n = 0
    nb = 0
    while True:
        if n >= out.shape[0]:
            return -1, 0
        # the crack from corner (i, j) along d; the foreground pixel on its left
        out[n, 0] = j - 0.5 + 0.5 * dc[d]
        out[n, 1] = i - 0.5 + 0.5 * dr[d]
        if d == 0:
            pr, pc = i - 1, j
        elif d == 1:
            pr, pc = i, j
        elif d == 2:
            pr, pc = i, j - 1
        else:
            pr, pc = i - 1, j - 1
        if seen[pr, pc] == 0:
            seen[pr, pc] = 1
            nb += 1
        n += 1
        i += dr[d]
        j += dc[d]
        # the two pixels ahead of corner (i, j): on the left and on the right of heading d
        if d == 0:
            left, right = fg[i - 1, j], fg[i, j]
        elif d == 1:
            left, right = fg[i, j], fg[i, j - 1]
        elif d == 2:
            left, right = fg[i, j - 1], fg[i - 1, j - 1]
        else:
            left, right = fg[i - 1, j - 1], fg[i - 1, j]
        if left == 0:
            d = (d + 3) % 4
        elif right != 0:
            d = (d + 1) % 4
        if i == i_s and j == j_s and d == d_s:
            return n, nb


@njit
def _component_size(fg, r0, c0, stack):
    """Pixels of the 4-connected component of padded ``fg`` through (r0, c0) (a flood fill; clears it)."""
    top = 0
    stack[0, 0], stack[0, 1] = r0, c0
    fg[r0, c0] = 0
    size = 0
    while top >= 0:
        r, c = stack[top, 0], stack[top, 1]
        top -= 1
        size += 1
        for k in range(4):
            rr, cc = r + (k == 1) - (k == 3), c + (k == 0) - (k == 2)
            if fg[rr, cc] != 0:
                fg[rr, cc] = 0
                top += 1
                stack[top, 0], stack[top, 1] = rr, cc
    return size


def single_component(crop: np.ndarray) -> bool:
    """Whether ``crop``'s foreground is one 4-connected component."""
    fg = np.pad(crop, 1).astype(np.uint8)
    total = int(np.count_nonzero(fg))
    if total == 0:
        return False
    r0, c0 = divmod(int(np.argmax(fg.ravel())), fg.shape[1])
    return _component_size(fg, r0, c0, np.empty((total + 1, 2), dtype=np.int64)) == total


def trace_outer(crop: np.ndarray):
    """The outer boundary of the 4-connected component through ``crop``'s top-most, left-most pixel.

    Args:
        crop: ``(H, W)`` bool mask with at least one foreground pixel.

    Returns:
        ``(M, 2)`` float64 (x, y) vertices in the crop's pixel coordinates (the closing vertex not
        repeated) and the number of distinct foreground pixels on the boundary.
    """
    fg = np.pad(crop, 1).astype(np.uint8)
    flat = int(np.argmax(fg.ravel()))
    r0, c0 = divmod(flat, fg.shape[1])
    out = np.empty((2 * (fg.shape[0] + fg.shape[1]) + 8 * int(crop.sum()) + 8, 2))
    seen = np.zeros(fg.shape, dtype=np.uint8)
    n, nb = _trace(fg, r0, c0, _DR, _DC, out, seen)
    return out[:n] - 1.0, int(nb)
