"""Texture mapping: the target image carried by its deformed mesh, anti-aliased, batched over frames.

Triangles are rasterised in torch, all at once: triangles are grouped by bounding-box size, each
group tests a stencil of pixel centres by broadcasting, and every covered pixel gets the texture
coordinate that its barycentric weights give on the rest mesh; the texture is sampled bilinearly
there (premultiplied by its alpha) and composited over the background. Anti-aliasing (default):
pixels within reach of the silhouette's outline are split into ``supersample x supersample``
sub-pixels, rasterised again at that resolution (only the triangles near them), and averaged, so
edges get fractional coverage; ``antialias="full"`` supersamples every pixel. On the CPU (no gradients
needed) the same steps run as compiled kernels, one frame per call (:mod:`.kernels`; ``backend="torch"``
keeps these torch ops, the reference and the GPU path): bit for bit the same values, about 8x faster.

Convention: pixel coordinates, x right, y down, pixel ``(row i, column j)`` centred at ``(x=j, y=i)``
in both the texture and the output.
"""
from __future__ import annotations

from typing import Optional, Sequence, Tuple, Union

import torch
import torch.nn.functional as F

from ..core.checks import as_tensor, batchify, check_finite, check_shape
from ..core.errors import InputError
from ..core.threads import torch_threads

_CHUNK = 1_000_000  # stencil pixels tested at once (cache-sized temporaries)
_PASS = 16_000_000  # sub-pixels of the frames rendered in one pass (bounds memory)


def _background(background, B: int, C: int, H: int, W: int, dtype) -> torch.Tensor:
    if background is None:
        return None
    bg = as_tensor(background, "background", dtype=dtype)
    if bg.dim() == 1:
        if bg.numel() != C:
            raise InputError(f"background: expected {C} colour values in [0, 1], got {bg.numel()}")
        return bg.view(1, C, 1, 1).expand(B, C, H, W)
    if bg.dim() == 3:
        check_shape(bg, "background", (C, H, W))
        return bg[None].expand(B, C, H, W)
    if bg.dim() == 4:
        check_shape(bg, "background", (B, C, H, W))
        return bg
    raise InputError(f"background: expected a colour (C,), an image (C, H, W) or frames (B, C, H, W), got shape "
                     f"{tuple(bg.shape)}")


_SIZES = (2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64, 96, 128, 192, 256, 384, 512, 768, 1024, 1536, 2048, 3072, 4096)


def stencils(vertices: torch.Tensor, faces: torch.Tensor, size: Tuple[int, int],
             select: Optional[torch.Tensor] = None) -> tuple:
    """The rasteriser's per-(frame, triangle) set-up, shared by :func:`rasterize` and the compiled path
    (:mod:`.kernels`): ``lo`` ``(BT, 2)`` the pixel box's corner, ``wh`` its width and height (float32),
    ``coef`` ``(BT, 8)``: barycentric ``l1 = coef0 + coef1 x + coef2 y``, ``l2 = coef3 + coef4 x + coef5 y``
    from the corner (and ``wh``), ``live`` (non-empty, non-degenerate, selected), and the stencil order:
    ``key`` (the box's size class, -1 not live) and ``order`` (``argsort(key)``: the claims' order)."""
    H, W = size
    tri = vertices[:, faces].reshape(-1, 3, 2).to(torch.float32)  # (BT, 3, 2)
    lo = torch.ceil(tri.min(1).values - 1e-4)
    hi = torch.floor(tri.max(1).values + 1e-4)
    lo[:, 0].clamp_(min=0)
    lo[:, 1].clamp_(min=0)
    hi[:, 0].clamp_(max=W - 1)
    hi[:, 1].clamp_(max=H - 1)
    wh = hi - lo + 1  # (BT, 2) bounding-box width and height in pixels
    a = tri[:, 0]
    e1, e2 = tri[:, 1] - a, tri[:, 2] - a
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    live = (wh.min(1).values >= 1) & (det.abs() > 1e-12)
    if select is not None:
        live &= select
    inv = torch.stack([e2[:, 1], -e2[:, 0], -e1[:, 1], e1[:, 0]], 1) / torch.where(live, det, torch.ones_like(det))[:, None]
    # barycentric l1, l2 are affine in (x, y): l = l_0 + cx x + cy y from the stencil's corner
    dx, dy = lo[:, 0] - a[:, 0], lo[:, 1] - a[:, 1]
    coef = torch.stack([inv[:, 0] * dx + inv[:, 1] * dy, inv[:, 0], inv[:, 1],
                        inv[:, 2] * dx + inv[:, 3] * dy, inv[:, 2], inv[:, 3], wh[:, 0], wh[:, 1]], 1)
    # stencil classes by width and height separately: little waste for long thin boxes
    sizes = torch.tensor(_SIZES, dtype=torch.float32)
    cw = torch.searchsorted(sizes, wh[:, 0].contiguous())
    chh = torch.searchsorted(sizes, wh[:, 1].contiguous())
    key = torch.where(live, cw * len(_SIZES) + chh, torch.full_like(cw, -1))
    return lo, wh, coef, live, key, torch.argsort(key)


def rasterize(vertices: torch.Tensor, faces: torch.Tensor, size: Tuple[int, int],
              select: Optional[torch.Tensor] = None, priority: Optional[torch.Tensor] = None) -> tuple:
    """Which triangle covers each pixel centre, with barycentric weights.

    Triangles are grouped by bounding-box size; each group tests an ``S x S`` stencil of pixel
    centres by broadcasting (no per-pixel gathers), and only the covered pixels are kept.

    Args:
        vertices: ``(B, V, 2)`` positions in pixels.
        faces: ``(T, 3)`` int64.
        size: ``(H, W)`` of the pixel grid.
        select: optional ``(B * T,)`` bool: rasterise only these (frame, triangle) pairs.
        priority: optional ``(T,)`` depth order: where triangles overlap (a limb across the body), the
            highest wins; ties (and no priority) go to the lowest triangle index.

    Returns:
        ``(index, triangle, weights)``: 1-D int64 flat index ``(b * H + y) * W + x`` of every covered
        pixel (each at most once: where triangles overlap, one of them wins), the covering triangle,
        and ``(N, 3)`` float32 barycentric weights.

    Convention: pixel ``(row i, column j)`` centred at ``(x=j, y=i)``.
    """
    H, W = size
    B, T = vertices.shape[0], faces.shape[0]
    lo, wh, coef, live, key, order = stencils(vertices, faces, size, select)
    base = (torch.arange(B * T) // T) * (H * W) + lo[:, 1].to(torch.int64) * W + lo[:, 0].to(torch.int64)
    keys, counts = torch.unique_consecutive(key[order], return_counts=True)
    idx_all, tri_all, l1_all, l2_all = [], [], [], []
    eps = 1e-5
    startk = 0
    for kk, cnt in zip(keys.tolist(), counts.tolist()):
        group = order[startk:startk + cnt]
        startk += cnt
        if kk < 0:
            continue
        Sx, Sy = _SIZES[kk // len(_SIZES)], _SIZES[kk % len(_SIZES)]
        xs = torch.arange(Sx, dtype=torch.float32).view(1, 1, Sx)
        ys = torch.arange(Sy, dtype=torch.float32).view(1, Sy, 1)
        per = max(1, _CHUNK // (Sx * Sy))
        for c0 in range(0, group.numel(), per):
            sc = group[c0:c0 + per]
            c = coef[sc].unsqueeze(-1).unsqueeze(-1)  # (n, 8, 1, 1)
            l1 = c[:, 0] + c[:, 1] * xs + c[:, 2] * ys
            l2 = c[:, 3] + c[:, 4] * xs + c[:, 5] * ys
            inside = (l1 >= -eps) & (l2 >= -eps) & (l1 + l2 <= 1 + eps) & (xs < c[:, 6]) & (ys < c[:, 7])
            k, iy, ix = torch.nonzero(inside, as_tuple=True)
            flat = (k * Sy + iy) * Sx + ix
            l1_all.append(l1.view(-1)[flat])
            l2_all.append(l2.view(-1)[flat])
            t = sc[k]
            tri_all.append(t)
            idx_all.append(base[t] + iy * W + ix)
    if not idx_all:
        z = torch.zeros(0, dtype=torch.int64)
        return z, z, torch.zeros(0, 3)
    idx, t = torch.cat(idx_all), torch.cat(tri_all)
    l1, l2 = torch.cat(l1_all), torch.cat(l2_all)
    # one triangle per pixel: shared edges, folds and overlapping parts claim pixels more than once
    counts = torch.bincount(idx, minlength=B * H * W)
    cand = torch.nonzero(counts[idx] > 1)[:, 0]
    if cand.numel():
        tt = t[cand] % T
        if priority is None:
            rank, R = torch.zeros_like(tt), 1
        else:
            levels, inv = torch.unique(torch.as_tensor(priority).to(torch.float64), return_inverse=True)
            rank, R = inv[tt], len(levels)
        key = idx[cand] * (R * T) + (R - 1 - rank) * T + tt  # pixel, then higher priority, then lower index
        order = torch.argsort(key)
        sk = idx[cand][order]
        dup = torch.zeros_like(sk, dtype=torch.bool)
        dup[1:] = sk[1:] == sk[:-1]  # keep the best claim of each pixel
        drop = cand[order[dup]]
        if drop.numel():
            keep = torch.ones(idx.numel(), dtype=torch.bool)
            keep[drop] = False
            idx, t, l1, l2 = idx[keep], t[keep], l1[keep], l2[keep]
    return idx, t % T, torch.stack([1 - l1 - l2, l1, l2], 1)


def _sample(premul, tab, tri, w, Wt: int, Ht: int) -> torch.Tensor:
    """``(4, N)`` premultiplied colours at the barycentric points ``(tri, w)``."""
    tb = tab[tri]  # (N, 6): per-triangle affine texture map
    uv = tb[:, 0:2] + w[:, 1:2] * tb[:, 2:4] + w[:, 2:3] * tb[:, 4:6]  # texture pixels
    grid = torch.stack([2 * uv[:, 0] / max(Wt - 1, 1) - 1, 2 * uv[:, 1] / max(Ht - 1, 1) - 1], -1)
    return F.grid_sample(premul[None], grid.view(1, 1, -1, 2), mode="bilinear", padding_mode="border",
                         align_corners=True)[0, :, 0]


def _to_pixel(idx: torch.Tensor, Ws: int, W: int, s: int) -> torch.Tensor:
    """Flat sub-pixel index ``(b * Hs + ys) * Ws + xs`` -> flat pixel index ``(b * H + ys // s) * W + xs // s``."""
    row = torch.div(idx, Ws, rounding_mode="floor")  # b * Hs + ys
    col = idx - row * Ws
    if s & (s - 1) == 0:  # power of two: shifts are much cheaper than integer division
        sh = s.bit_length() - 1
        return (row >> sh) * W + (col >> sh)
    return torch.div(row, s, rounding_mode="floor") * W + torch.div(col, s, rounding_mode="floor")


def _render_supersampled(premul, tab, f, vp, H, W, s, Wt, Ht, priority=None) -> torch.Tensor:
    """``(nb * H * W, 4)``: every pixel the mean of its ``s x s`` sub-pixels."""
    nb = vp.shape[0]
    idx, tri, w = rasterize((vp + 0.5) * s - 0.5, f, (H * s, W * s), priority=priority)  # output pixels -> sub-pixel index space
    col = _sample(premul, tab, tri, w, Wt, Ht)
    acc = torch.zeros(nb * H * W, 4)
    acc.index_add_(0, _to_pixel(idx, W * s, W, s), col.T * (1.0 / (s * s)))
    return acc


def _boundary_edges(f: torch.Tensor) -> torch.Tensor:
    """``(E, 2)`` edges used by exactly one triangle (the outline loops)."""
    e = torch.sort(torch.cat([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), 1).values
    uniq, counts = torch.unique(e, dim=0, return_counts=True)
    return uniq[counts == 1]


def _edge_pixels(vp: torch.Tensor, edges: torch.Tensor, H: int, W: int, rho: float) -> torch.Tensor:
    """``(nb * H * W,)`` bool: pixels whose centre is within ``rho`` of an outline edge."""
    nb, E = vp.shape[0], edges.shape[0]
    mark = torch.zeros(nb * H * W, dtype=torch.bool)
    if E == 0:
        return mark
    p0 = vp[:, edges[:, 0]].reshape(-1, 2)
    p1 = vp[:, edges[:, 1]].reshape(-1, 2)
    lo = torch.ceil(torch.minimum(p0, p1) - rho).clamp_min(0)
    hi = torch.floor(torch.maximum(p0, p1) + rho)
    hi[:, 0].clamp_(max=W - 1)
    hi[:, 1].clamp_(max=H - 1)
    wh = (hi - lo + 1).clamp_min(0).to(torch.int64)
    n = wh[:, 0] * wh[:, 1]
    sel = torch.repeat_interleave(torch.arange(n.numel()), n)
    if sel.numel() == 0:
        return mark
    first = torch.cumsum(n, 0) - n
    off = torch.arange(sel.numel()) - first[sel]
    wx = wh[sel, 0]
    px = lo[sel, 0] + (off % wx).to(lo.dtype)
    py = lo[sel, 1] + torch.div(off, wx, rounding_mode="floor").to(lo.dtype)
    a, d = p0[sel], p1[sel] - p0[sel]
    t = (((px - a[:, 0]) * d[:, 0] + (py - a[:, 1]) * d[:, 1]) / (d * d).sum(1).clamp_min(1e-12)).clamp(0, 1)
    dist2 = (px - a[:, 0] - t * d[:, 0]) ** 2 + (py - a[:, 1] - t * d[:, 1]) ** 2
    near = dist2 <= rho * rho
    b = torch.div(sel[near], E, rounding_mode="floor")
    mark[(b * H + py[near].to(torch.int64)) * W + px[near].to(torch.int64)] = True
    return mark


def _near_edges(vp: torch.Tensor, f: torch.Tensor, edge: torch.Tensor, H: int, W: int) -> torch.Tensor:
    """``(nb * T,)`` bool: the (frame, triangle) pairs whose box (+- half a pixel) meets an edge pixel: the
    only ones that can cover sub-pixels of edge pixels."""
    nb, T = vp.shape[0], f.shape[0]
    grid = edge.view(nb, H, W).to(torch.int32)
    integral = F.pad(grid.cumsum(1).cumsum(2), (1, 0, 1, 0))  # (nb, H + 1, W + 1)
    tri_xy = vp[:, f]  # (nb, T, 3, 2)
    lo = torch.ceil(tri_xy.amin(2) - 0.5).clamp_min(0).to(torch.int64)
    hi = torch.floor(tri_xy.amax(2) + 0.5).to(torch.int64)
    hi[..., 0].clamp_(max=W - 1)
    hi[..., 1].clamp_(max=H - 1)
    ok = (hi >= lo).all(-1)
    lo, hi = torch.minimum(lo, hi), hi
    bi = torch.arange(nb)[:, None].expand(nb, T)
    count = (integral[bi, hi[..., 1] + 1, hi[..., 0] + 1] - integral[bi, lo[..., 1], hi[..., 0] + 1]
             - integral[bi, hi[..., 1] + 1, lo[..., 0]] + integral[bi, lo[..., 1], lo[..., 0]])
    return (ok & (count > 0)).reshape(-1)


def _render_edges(premul, tab, f, boundary, vp, H, W, s, Wt, Ht, priority=None) -> torch.Tensor:
    """``(nb * H * W, 4)``: colour at pixel centres; supersampled coverage where the outline passes."""
    nb = vp.shape[0]
    idx, tri, w = rasterize(vp, f, (H, W), priority=priority)
    acc = torch.zeros(nb * H * W, 4)
    acc[idx] = _sample(premul, tab, tri, w, Wt, Ht).T
    # a pixel farther than rho from the outline has all its sub-pixels on one side of it
    rho = (0.5 - 0.5 / s) * 2 ** 0.5 + 1e-4
    edge = _edge_pixels(vp, boundary, H, W, rho)
    if not bool(edge.any()):
        return acc
    sidx, stri, sw = rasterize((vp + 0.5) * s - 0.5, f, (H * s, W * s), select=_near_edges(vp, f, edge, H, W),
                               priority=priority)
    pix = _to_pixel(sidx, W * s, W, s)
    keep = edge[pix]
    pix, stri, sw = pix[keep], stri[keep], sw[keep]
    acc_e = torch.zeros(nb * H * W, 4)
    acc_e.index_add_(0, pix, _sample(premul, tab, stri, sw, Wt, Ht).T * (1.0 / (s * s)))
    acc[edge] = acc_e[edge]
    return acc


def _render_compiled(prep: "TextureRenderer", vp, H, W, bg, out, workers: int) -> None:
    """:func:`_render_edges` (``prep.boundary`` given) or :func:`_render_supersampled` (None), then the
    compositing over ``bg`` ``(nb, 3, H, W)`` (None: straight RGBA), into ``out`` ``(nb, 3 or 4, H, W)``, by
    the compiled kernels (:mod:`.kernels`), frame by frame over the shared thread pool: the same pixels,
    bit for bit (the per-triangle set-up, :func:`stencils`, is the torch path's own)."""
    import numpy as np

    from ..core.threads import shared_pool
    from . import kernels

    f, boundary, s = prep.faces, prep.boundary, prep.supersample
    fnp, bnp, rank, pm, tb = prep.arrays()
    nb, T = vp.shape[0], f.shape[0]
    full = boundary is None
    workers = min(nb, workers)

    def frames(fn) -> None:
        def span(k: int) -> None:
            for b in range(k * nb // workers, (k + 1) * nb // workers):
                fn(b)
        if workers > 1:  # the kernels release the GIL; one span of frames per worker
            list(shared_pool().map(span, range(workers)))
        else:
            span(0)

    vnp = vp.contiguous().numpy()
    if full:
        edge = np.ones((1, H * W), dtype=bool)
        select = None
    else:
        rho = (0.5 - 0.5 / s) * 2 ** 0.5 + 1e-4  # as _render_edges
        edge = np.zeros((nb, H * W), dtype=bool)
        sel = np.zeros((nb, T), dtype=bool)
        frames(lambda b: kernels.edge_pixels(vnp[b], bnp, fnp, H, W, rho, edge[b], sel[b]))
        select = torch.from_numpy(sel.reshape(-1))

    def arrays(vertices, size, select=None):  # in the kernel's order: coef, lo, wh, live, (order)
        lo, wh, coef, live, _, order = stencils(vertices, f, size, select)
        return coef.contiguous().numpy(), lo.to(torch.int64).numpy(), wh.to(torch.int64).numpy(), live.numpy(), order

    if full:
        z = np.zeros((nb * T, 2), dtype=np.int64)
        P = (np.zeros((nb * T, 8), dtype=np.float32), z, z, np.zeros(nb * T, dtype=bool))
    else:
        P = arrays(vp, (H, W))[:4]
    *S, order = arrays((vp + 0.5) * s - 0.5, (H * s, W * s), select)
    pos = torch.empty_like(order)
    pos[order] = torch.arange(order.numel())  # where each (frame, triangle) comes in the torch path's claims
    pos = pos.numpy()
    fused = kernels.fused_sampling()
    bgnp = np.zeros((nb, 0, 0, 0), dtype=np.float32) if bg is None else bg.numpy()
    res = out.numpy().reshape(nb, out.shape[1], H * W)

    def run(b: int) -> None:
        r = slice(b * T, (b + 1) * T)
        acc = np.zeros((4, H * W), dtype=np.float32)
        kernels.render_frame(pm, tb, rank, P[0][r], P[1][r], P[2][r], P[3][r], S[0][r], S[1][r], S[2][r], S[3][r],
                             pos[r], edge[0 if full else b], H, W, s, full, fused, acc)
        kernels.finish_frame(acc, np.ascontiguousarray(bgnp[b]), res[b])  # one array layout: one compilation

    frames(run)


def _premultiplied(tex: torch.Tensor) -> torch.Tensor:
    """``(4, H, W)`` float32 premultiplied RGBA of a checked ``(3 or 4, H, W)`` texture (opaque where RGB):
    the renderers filter premultiplied colours (no dark fringes)."""
    rgba = tex if tex.shape[0] == 4 else torch.cat([tex, torch.ones(1, *tex.shape[1:], dtype=tex.dtype)], 0)
    rgba = rgba.to(torch.float32)
    return torch.cat([rgba[:3] * rgba[3:], rgba[3:]], 0)


class TextureRenderer:
    """:func:`render_textured`'s set-up, paid once for any number of calls (a clip rendered in chunks):
    the texture checked and premultiplied, the per-triangle texture map, the outline's edges, the
    layers' ranks and the compiled kernels' numpy views of them. :meth:`render` draws frames; the
    arguments are :func:`render_textured`'s.

    Raises:
        InputError: as :func:`render_textured`, for the arguments given here.
    """

    def __init__(self, texture, rest_vertices, faces, supersample: int = 2, antialias: str = "edges",
                 priority=None, backend: str = "auto"):
        tex = as_tensor(texture, "texture")
        if not tex.is_floating_point():
            tex = tex.to(torch.float32) / 255.0
        C, Ht, Wt = check_shape(tex, "texture", ("C", "H", "W")).values()
        if C not in (3, 4):
            raise InputError(f"texture: expected 3 (RGB) or 4 (RGBA) channels first, got shape {tuple(tex.shape)}")
        check_finite(tex, "texture")
        rest = as_tensor(rest_vertices, "rest_vertices", dtype=torch.float32)
        check_shape(rest, "rest_vertices", ("V", 2))
        f = as_tensor(faces, "faces").to(torch.int64)
        check_shape(f, "faces", ("T", 3))
        if not isinstance(supersample, int) or supersample < 1:
            raise InputError(f"supersample: expected an integer >= 1, got {supersample!r}")
        if priority is not None:
            priority = as_tensor(priority, "priority", dtype=torch.float64)
            check_shape(priority, "priority", (f.shape[0],))
            check_finite(priority, "priority")
        if antialias not in ("edges", "full"):
            raise InputError(f"antialias: expected 'edges' or 'full', got {antialias!r}")
        if backend not in ("auto", "torch", "numba"):
            raise InputError(f"backend: expected 'auto', 'torch' or 'numba', got {backend!r}")
        self.texture, self.rest, self.faces, self.priority = tex, rest, f, priority
        self.supersample, self.antialias, self.backend = supersample, antialias, backend
        self.premul = _premultiplied(tex)
        ra = rest[f[:, 0]]
        self.tab = torch.cat([ra, rest[f[:, 1]] - ra, rest[f[:, 2]] - ra], 1)  # per-triangle affine texture map
        self.boundary = _boundary_edges(f) if (supersample > 1 and antialias == "edges") else None
        self._arrays = None

    def arrays(self) -> tuple:
        """The compiled kernels' inputs, made once: faces, outline edges (None), layer ranks, premultiplied
        texture and texture map as numpy arrays."""
        if self._arrays is None:
            import numpy as np

            T = self.faces.shape[0]
            rank = (np.zeros(T, dtype=np.int64) if self.priority is None else
                    torch.unique(self.priority, return_inverse=True)[1].numpy().astype(np.int64))
            self._arrays = (self.faces.contiguous().numpy(),
                            None if self.boundary is None else self.boundary.contiguous().numpy(), rank,
                            self.premul.detach().contiguous().numpy(),
                            self.tab.detach().to(torch.float32).contiguous().numpy())
        return self._arrays

    def render(self, vertices, size: Optional[Tuple[int, int]] = None,
               background: Union[None, Sequence[float], torch.Tensor] = (1.0, 1.0, 1.0)) -> torch.Tensor:
        """``(B, 3, H, W)`` frames (``(B, 4, H, W)`` with ``background=None``; unbatched input drops B) of the
        mesh at ``vertices`` ``(V, 2)`` or ``(B, V, 2)``: see :func:`render_textured`."""
        tex, f, s, priority = self.texture, self.faces, self.supersample, self.priority
        Ht, Wt = tex.shape[1:]
        V = self.rest.shape[0]
        v = as_tensor(vertices, "vertices", dtype=torch.float32)
        v, unbatched = batchify(v, 2)
        B = check_shape(v, "vertices", ("B", V, 2))["B"]
        check_finite(v, "vertices")
        H, W = (Ht, Wt) if size is None else (int(size[0]), int(size[1]))
        if H < 1 or W < 1:
            raise InputError(f"size: expected positive (H, W), got {size!r}")
        Hs, Ws = H * s, W * s
        backend = self.backend
        grads = torch.is_grad_enabled() and (v.requires_grad or tex.requires_grad)  # the torch path differentiates
        compiled = backend != "torch" and v.device.type == "cpu" and tex.device.type == "cpu" and not grads
        if backend == "numba" and grads:
            raise InputError("backend='numba': the compiled path does not differentiate; texture or vertices require "
                             "gradients, use 'auto' or 'torch'")
        if compiled:
            from . import kernels  # numba loads here, not with the package
            if not kernels.available():
                if backend == "numba":
                    raise InputError("backend='numba': numba is not importable here (pip install numba), use "
                                     "'auto' or 'torch'")
                compiled = False
        elif backend == "numba":
            raise InputError(f"backend='numba': the compiled path renders CPU tensors, got {v.device.type} tensors")
        per = max(1, int(_PASS // max(1, Hs * Ws)))  # frames per pass: bounded sub-pixel buffers
        bg = _background(background, B, 3, H, W, torch.float32)
        if compiled:
            res = torch.empty(B, 4 if bg is None else 3, H, W)
            workers = min(B, torch.get_num_threads(), 4)
            # the set-up's small torch ops on one thread: on a loaded machine waiting for a second one costs more
            with torch_threads(1):
                self.arrays()
                for b0 in range(0, B, per):
                    vp = v[b0:b0 + per]
                    _render_compiled(self, vp, H, W, None if bg is None else bg[b0:b0 + vp.shape[0]],
                                     res[b0:b0 + vp.shape[0]], workers)
            return res[0] if unbatched else res
        premul, tab, boundary = self.premul, self.tab, self.boundary
        if grads and tex.requires_grad:  # a fresh graph per render: the cached one is freed by the first backward
            premul = _premultiplied(tex)
        out = torch.zeros(B, 4, H, W)
        for b0 in range(0, B, per):
            vp = v[b0:b0 + per]
            nb = vp.shape[0]
            if boundary is None:
                acc = _render_supersampled(premul, tab, f, vp, H, W, s, Wt, Ht, priority)
            else:
                acc = _render_edges(premul, tab, f, boundary, vp, H, W, s, Wt, Ht, priority)
            out[b0:b0 + nb] = acc.view(nb, H, W, 4).permute(0, 3, 1, 2)
        if bg is None:
            a = out[:, 3:]
            rgb = torch.where(a > 0, out[:, :3] / a.clamp_min(1e-8), torch.zeros_like(out[:, :3]))
            res = torch.cat([rgb, a], 1).clamp(0, 1)
        else:
            res = (out[:, :3] + (1 - out[:, 3:]) * bg).clamp(0, 1)
        return res[0] if unbatched else res


def render_textured(texture, rest_vertices, faces, vertices, size: Optional[Tuple[int, int]] = None,
                    background: Union[None, Sequence[float], torch.Tensor] = (1.0, 1.0, 1.0),
                    supersample: int = 2, antialias: str = "edges", priority=None,
                    backend: str = "auto") -> torch.Tensor:
    """Warp ``texture`` by the mesh: rest positions in the texture, deformed positions per frame.

    Args:
        texture: ``(C, Ht, Wt)`` float image in [0, 1], C = 3 (RGB) or 4 (RGBA, alpha used as coverage).
        rest_vertices: ``(V, 2)`` mesh vertices in texture pixels.
        faces: ``(T, 3)`` int64.
        vertices: ``(V, 2)`` or ``(B, V, 2)`` deformed vertices in output pixels.
        size: ``(H, W)`` of the output; default the texture's size.
        background: RGB colour ``(3,)``, an image ``(3, H, W)`` or frames ``(B, 3, H, W)`` in [0, 1];
            ``None`` returns RGBA with straight (non-premultiplied) alpha instead of compositing.
        supersample: sub-pixels per pixel along each axis (1 = no anti-aliasing).
        antialias: ``"edges"`` (default): coverage is supersampled where the silhouette's outline passes
            within a pixel, colour elsewhere is the bilinear texture at the pixel centre (like MSAA);
            ``"full"``: every pixel averages its ``supersample^2`` sub-pixels (slower, also box-filters
            the texture).
        priority: optional ``(T,)`` per-triangle depth order: where parts of the deformed mesh overlap,
            the triangle with the highest value is drawn (e.g. an arm in front of the body); default: the
            lowest triangle index.
        backend: ``"numba"``: the compiled CPU kernels (:mod:`~torchretarget.render.kernels`, CPU tensors,
            about 8x faster); ``"torch"``: torch ops (any device, differentiable in the texture and the
            vertices); ``"auto"``: numba for CPU tensors that need no gradients where it imports, else torch.
            Both give the same values, bit for bit.

    Returns:
        ``(B, 3, H, W)`` (or ``(B, 4, H, W)`` with ``background=None``; unbatched input drops B).

    Convention: pixel coordinates, x right, y down, pixel ``(row i, column j)`` centred at ``(x=j, y=i)``.
    """
    return TextureRenderer(texture, rest_vertices, faces, supersample=supersample, antialias=antialias,
                           priority=priority, backend=backend).render(vertices, size=size, background=background)
