"""Compiled CPU kernels (numba) for :func:`~torchretarget.render.texture.render_textured`.

The torch path in :mod:`.texture` stays the reference and the GPU path. On the CPU it builds
frame-sized temporaries for every stencil class, sorts claims and counts them in buffers of all
the frames' sub-pixels: for a 768 x 652 canvas, 2 x 2 supersampled at the outline, about 0.3 s a
frame. Here one frame is one compiled call (GIL released, frames over the shared thread pool) that
walks each triangle's pixel box, keeps a per-pixel claim (the depth order, then the lowest index:
the torch path's rule), and samples the texture only for the winning claims.

Bit-for-bit the torch path's arithmetic (float32, same operation order, no FMA contraction), so the
frames are identical: the stencil coefficients come from the same torch code
(:func:`~torchretarget.render.texture.stencils`), the barycentric tests, the texture coordinates and
the bilinear sample (``grid_sample``'s CPU kernel: ``(g + 1) * (size - 1) / 2``, border clamp,
corner weights ``(1 - dy)(1 - dx), (1 - dy) dx, dy (1 - dx), dy dx`` summed in that order) are
written as the torch ops evaluate them, and an anti-aliased pixel adds its sub-pixels in the order
the torch path's ``index_add_`` meets them (its triangles' stencil order, then row-major). Tests
check equality on real characters.

Compiled on first use (a few seconds) and cached on disk next to this file; ``available()`` is
False when numba cannot be imported, and callers then use the torch path.
"""
from __future__ import annotations

import functools

import numpy as np

from ..core.jit import available, njit as _jit  # bit-exact (no fastmath): the kernels equal the torch path

__all__ = ["available", "edge_pixels", "finish_frame", "fused_sampling", "render_frame"]

_EPS = np.float32(1e-5)  # the torch path's barycentric tolerance, as float32 (as torch compares)
_ONE_EPS = np.float32(1 + 1e-5)


@functools.lru_cache(maxsize=1)
def fused_sampling() -> bool:
    """Whether torch's CPU ``grid_sample`` sums its four corners with fused multiply-adds (its kernels built
    for AVX2 / AVX-512 do: the compiler contracts them; a portable build does not): found once by sampling
    a small random texture both ways and comparing with torch's own result."""
    import torch
    import torch.nn.functional as F

    g = torch.Generator().manual_seed(0)
    premul = torch.rand(4, 9, 11, generator=g)
    tab = torch.tensor([[0.0, 0.0, 10.0, 0.0, 0.0, 8.0]])
    w = torch.rand(512, 2, generator=g)
    uv = tab[0, 0:2] + w[:, 0:1] * tab[0, 2:4] + w[:, 1:2] * tab[0, 4:6]
    grid = torch.stack([2 * uv[:, 0] / 10 - 1, 2 * uv[:, 1] / 8 - 1], -1)
    ref = F.grid_sample(premul[None], grid.view(1, 1, -1, 2), mode="bilinear", padding_mode="border",
                        align_corners=True)[0, :, 0].numpy()
    out = np.zeros((4, 512), dtype=np.float32)
    _probe(premul.numpy(), tab.numpy(), w.numpy(), True, out)
    return bool(np.array_equal(out, ref))


@_jit
def _claim(coef, lo, wh, live, rank, W, slot, best, l1s, l2s, sub):
    """Rasterise every live triangle into ``best`` (winning triangle per slot, -1 none) with its
    barycentric ``l1s, l2s``. With ``sub == 1`` the slots are the pixels (``y * W + x``); with ``sub > 1``
    coordinates are sub-pixels of a ``W * sub``-wide grid, and ``slot[p]`` is the first of pixel ``p``'s
    ``sub * sub`` slots (row-major; -1: the pixel is not wanted)."""
    for t in range(coef.shape[0]):
        if not live[t]:
            continue
        c0, c1, c2 = coef[t, 0], coef[t, 1], coef[t, 2]
        c3, c4, c5 = coef[t, 3], coef[t, 4], coef[t, 5]
        x0, y0 = lo[t, 0], lo[t, 1]
        rt = rank[t]
        px0 = x0 // sub
        rx0 = x0 - px0 * sub
        for iy in range(wh[t, 1]):
            fy = np.float32(iy)
            Y = y0 + iy
            py = Y // sub
            row = py * W
            ry = (Y - py * sub) * sub
            px, rx = px0, rx0  # the pixel and sub-column of X, stepped without divisions
            for ix in range(wh[t, 0]):
                if sub > 1:
                    k = slot[row + px]
                    if k >= 0:
                        k += ry + rx
                    rx += 1
                    if rx == sub:
                        rx = 0
                        px += 1
                    if k < 0:
                        continue
                else:
                    k = row + x0 + ix
                fx = np.float32(ix)
                l1 = (c0 + c1 * fx) + c2 * fy
                l2 = (c3 + c4 * fx) + c5 * fy
                if l1 >= -_EPS and l2 >= -_EPS and l1 + l2 <= _ONE_EPS:
                    b = best[k]
                    if b < 0 or rt > rank[b]:  # ties: the lowest index, met first, stays
                        best[k] = t
                        l1s[k] = l1
                        l2s[k] = l2


@_jit
def _fma(a, b, c):
    """``a * b + c`` rounded once to float32 (the product is exact in float64; the float64 sum's second
    rounding differs from a true fused multiply-add only on exact float32 half-way cases)."""
    return np.float32(np.float64(a) * np.float64(b) + np.float64(c))


@_jit
def _sample(premul, tab, t, l1, l2, out, p, scale, fused):
    """``out[:, p] += scale * texture(uv)``: bilinear, border-clamped, ``grid_sample(align_corners=True)``'s float32 steps."""
    Ht, Wt = premul.shape[1], premul.shape[2]
    one, two = np.float32(1.0), np.float32(2.0)
    u = (tab[t, 0] + l1 * tab[t, 2]) + l2 * tab[t, 4]
    v = (tab[t, 1] + l1 * tab[t, 3]) + l2 * tab[t, 5]
    gx = two * u / np.float32(max(Wt - 1, 1)) - one
    gy = two * v / np.float32(max(Ht - 1, 1)) - one
    x = (gx + one) * np.float32((Wt - 1) / 2)
    y = (gy + one) * np.float32((Ht - 1) / 2)
    x = min(max(x, np.float32(0.0)), np.float32(Wt - 1))
    y = min(max(y, np.float32(0.0)), np.float32(Ht - 1))
    xw, yn = np.floor(x), np.floor(y)
    w = x - xw
    e = one - w
    n = y - yn
    s = one - n
    nw, ne, sw, se = s * e, s * w, n * e, n * w
    ix, iy = int(xw), int(yn)
    right, down = ix + 1 < Wt, iy + 1 < Ht
    for c in range(4):  # a corner outside the texture reads 0 there
        a = premul[c, iy, ix] * nw
        b = premul[c, iy, ix + 1] if right else np.float32(0.0)
        d = premul[c, iy + 1, ix] if down else np.float32(0.0)
        g = premul[c, iy + 1, ix + 1] if right and down else np.float32(0.0)
        if fused:  # torch's compiled kernel contracts the sum into fused multiply-adds (AVX2/AVX-512 builds)
            a = _fma(g, se, _fma(d, sw, _fma(b, ne, a)))
        else:
            a = ((a + b * ne) + d * sw) + g * se
        if scale == one:
            out[c, p] = a
        else:
            out[c, p] += a * scale


@_jit
def _probe(premul, tab, w, fused, out):
    for p in range(w.shape[0]):
        _sample(premul, tab, 0, w[p, 0], w[p, 1], out, p, np.float32(1.0), fused)


@_jit
def render_frame(premul, tab, rank, coef_p, lo_p, wh_p, live_p, coef_s, lo_s, wh_s, live_s, pos_s, edge, H, W, s,
                 full, fused, acc):
    """One frame into ``acc`` ``(4, H * W)`` premultiplied RGBA (zeros on entry).

    Pixel centres by ``coef_p...`` (skipped when ``full``), then the sub-pixels (``s x s``) of the
    pixels marked in ``edge`` by ``coef_s...`` (every pixel when ``full``), averaged; ``pos_s`` is each
    triangle's position in the torch path's stencil order (the order its sub-pixels are added in);
    ``fused``: the bilinear sum as fused multiply-adds (:func:`fused_sampling`).
    """
    n = H * W
    if not full:
        best = np.full(n, -1, np.int64)
        l1s = np.empty(n, np.float32)
        l2s = np.empty(n, np.float32)
        _claim(coef_p, lo_p, wh_p, live_p, rank, W, best, best, l1s, l2s, 1)
        for p in range(n):
            if best[p] >= 0 and not edge[p]:  # edge pixels are sub-sampled below
                _sample(premul, tab, best[p], l1s[p], l2s[p], acc, p, np.float32(1.0), fused)
    ss = s * s
    slot = np.full(n, -1, np.int64)
    m = 0
    for p in range(n):
        if full or edge[p]:
            slot[p] = m * ss
            m += 1
    if m == 0:
        return
    best = np.full(m * ss, -1, np.int64)
    l1s = np.empty(m * ss, np.float32)
    l2s = np.empty(m * ss, np.float32)
    _claim(coef_s, lo_s, wh_s, live_s, rank, W, slot, best, l1s, l2s, s)
    scale = np.float32(1.0 / ss)
    order = np.empty(ss, np.int64)
    keys = np.empty(ss, np.int64)
    for p in range(n):
        k0 = slot[p]
        if k0 < 0:
            continue
        for c in range(4):
            acc[c, p] = 0.0
        cnt = 0
        for j in range(ss):
            if best[k0 + j] >= 0:
                order[cnt] = j
                keys[cnt] = pos_s[best[k0 + j]] * ss + j
                cnt += 1
        for i in range(1, cnt):  # insertion sort of at most s * s claims by the torch path's order
            kj, oj = keys[i], order[i]
            q = i - 1
            while q >= 0 and keys[q] > kj:
                keys[q + 1], order[q + 1] = keys[q], order[q]
                q -= 1
            keys[q + 1], order[q + 1] = kj, oj
        for i in range(cnt):
            k = k0 + order[i]
            _sample(premul, tab, best[k], l1s[k], l2s[k], acc, p, scale, fused)


@_jit
def edge_pixels(vp, boundary, faces, H, W, rho, edge, select):
    """The torch path's ``_edge_pixels`` and ``_near_edges`` for one frame: ``edge`` ``(H * W,)`` marks the
    pixels whose centre is within ``rho`` of an outline edge ``boundary`` ``(E, 2)``, ``select`` ``(T,)``
    the triangles whose box (+- half a pixel) meets one of them; ``vp`` ``(V, 2)`` float32."""
    r = np.float32(rho)
    r2 = np.float32(rho * rho)
    zero, one, tiny = np.float32(0.0), np.float32(1.0), np.float32(1e-12)
    for i in range(boundary.shape[0]):
        ax, ay = vp[boundary[i, 0], 0], vp[boundary[i, 0], 1]
        bx, by = vp[boundary[i, 1], 0], vp[boundary[i, 1], 1]
        lx = max(np.ceil(min(ax, bx) - r), zero)
        ly = max(np.ceil(min(ay, by) - r), zero)
        hx = min(np.floor(max(ax, bx) + r), np.float32(W - 1))
        hy = min(np.floor(max(ay, by) + r), np.float32(H - 1))
        dx, dy = bx - ax, by - ay
        dd = max(dx * dx + dy * dy, tiny)
        for oy in range(int(max(hy - ly + one, zero))):
            py = ly + np.float32(oy)
            for ox in range(int(max(hx - lx + one, zero))):
                px = lx + np.float32(ox)
                t = ((px - ax) * dx + (py - ay) * dy) / dd
                t = min(max(t, zero), one)
                ex = (px - ax) - t * dx
                ey = (py - ay) - t * dy
                if ex * ex + ey * ey <= r2:
                    edge[int(py) * W + int(px)] = True
    half = np.float32(0.5)
    for t in range(faces.shape[0]):
        x0 = min(vp[faces[t, 0], 0], min(vp[faces[t, 1], 0], vp[faces[t, 2], 0]))
        y0 = min(vp[faces[t, 0], 1], min(vp[faces[t, 1], 1], vp[faces[t, 2], 1]))
        x1 = max(vp[faces[t, 0], 0], max(vp[faces[t, 1], 0], vp[faces[t, 2], 0]))
        y1 = max(vp[faces[t, 0], 1], max(vp[faces[t, 1], 1], vp[faces[t, 2], 1]))
        lx, ly = max(int(np.ceil(x0 - half)), 0), max(int(np.ceil(y0 - half)), 0)
        hx, hy = min(int(np.floor(x1 + half)), W - 1), min(int(np.floor(y1 + half)), H - 1)
        hit = False
        for y in range(ly, hy + 1):
            for x in range(lx, hx + 1):
                if edge[y * W + x]:
                    hit = True
                    break
            if hit:
                break
        select[t] = hit


@_jit
def finish_frame(acc, bg, out):
    """The torch path's last step for one frame: ``acc`` ``(4, H * W)`` premultiplied RGBA into ``out``:
    ``(3, H * W)`` composited over ``bg`` ``(3, H, W)``, or, with ``bg`` of shape ``(0, 0, 0)``, ``(4, H * W)``
    RGBA with straight alpha; clamped to [0, 1]."""
    zero, one, tiny = np.float32(0.0), np.float32(1.0), np.float32(1e-8)
    n = acc.shape[1]
    W = bg.shape[2]
    straight = bg.shape[0] == 0
    for p in range(n):
        a = acc[3, p]
        if straight:
            for c in range(3):
                v = acc[c, p] / max(a, tiny) if a > zero else zero
                out[c, p] = min(max(v, zero), one)
            out[3, p] = min(max(a, zero), one)
        else:
            k = one - a
            y, x = p // W, p % W
            for c in range(3):
                out[c, p] = min(max(acc[c, p] + k * bg[c, y, x], zero), one)
