"""A small shaded software renderer for triangle meshes: orthographic, Lambert, z-buffer.

Good enough for GIFs of source | target; not a substitute for a real renderer. Rasterisation is
vectorised over all triangles of a frame (numpy): every triangle's bounding-box pixels are tested
at once, and the z-buffer keeps the nearest sample per pixel.
"""
from __future__ import annotations

from typing import Optional, Sequence, Tuple, Union

import numpy as np
from tqdm.auto import tqdm

from ..core.checks import as_tensor, check_finite, check_shape
from ..core.errors import InputError

View = Union[str, Tuple[float, float]]
VIEWS = {"front": (0.0, 0.0), "side": (90.0, 0.0), "back": (180.0, 0.0), "top": (0.0, 89.9),
         "three_quarter": (45.0, 10.0)}


def view_rotation(view: View) -> np.ndarray:
    """The rotation from world to camera for ``view``: camera looks along -z, y up.

    ``"front"`` looks at the model from +z, ``"side"`` from +x, ``"back"`` from -z, ``"top"`` from
    +y, ``"three_quarter"`` from between +z and +x, a little above; ``(azimuth, elevation)`` in degrees turns the camera about the y axis from the front, then
    raises it.
    """
    if isinstance(view, str):
        if view not in VIEWS:
            raise InputError(f"view: expected one of {', '.join(map(repr, VIEWS))} or (azimuth, elevation), "
                             f"got {view!r}")
        az, el = VIEWS[view]
    else:
        try:
            az, el = (float(a) for a in view)
        except (TypeError, ValueError):
            raise InputError(f"view: expected a name or (azimuth, elevation) in degrees, got {view!r}") from None
    a, e = np.radians(az), np.radians(el)
    # camera at azimuth a about y: world -> camera rotates by -a about y, then by +e about x
    ry = np.array([[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]])
    rx = np.array([[1, 0, 0], [0, np.cos(e), -np.sin(e)], [0, np.sin(e), np.cos(e)]])
    return rx @ ry


def _raster(px: np.ndarray, depth: np.ndarray, faces: np.ndarray, shade: np.ndarray, h: int, w: int):
    """Nearest-triangle shade per pixel; ``px`` (V,2) in pixel units (x right, y down)."""
    tri = px[faces]  # (T,3,2)
    tz = depth[faces]
    lo = np.floor(tri.min(axis=1)).astype(np.int64)
    hi = np.ceil(tri.max(axis=1)).astype(np.int64)
    lo = np.clip(lo, 0, [w - 1, h - 1])
    hi = np.clip(hi, 0, [w - 1, h - 1])
    bw, bh = hi[:, 0] - lo[:, 0] + 1, hi[:, 1] - lo[:, 1] + 1
    area = (tri[:, 1, 0] - tri[:, 0, 0]) * (tri[:, 2, 1] - tri[:, 0, 1]) - \
           (tri[:, 2, 0] - tri[:, 0, 0]) * (tri[:, 1, 1] - tri[:, 0, 1])
    keep = np.abs(area) > 1e-12
    counts = np.where(keep, bw * bh, 0)
    tid = np.repeat(np.arange(len(faces)), counts)
    if tid.size == 0:
        return np.zeros((h, w)), np.zeros((h, w), dtype=bool)
    start = np.cumsum(counts) - counts
    local = np.arange(tid.size) - start[tid]
    x = lo[tid, 0] + local % bw[tid]
    y = lo[tid, 1] + local // bw[tid]
    cx, cy = x + 0.5, y + 0.5  # pixel centres
    t = tri[tid]
    a = area[tid]
    w0 = ((t[:, 1, 0] - cx) * (t[:, 2, 1] - cy) - (t[:, 2, 0] - cx) * (t[:, 1, 1] - cy)) / a
    w1 = ((t[:, 2, 0] - cx) * (t[:, 0, 1] - cy) - (t[:, 0, 0] - cx) * (t[:, 2, 1] - cy)) / a
    w2 = 1.0 - w0 - w1
    inside = (w0 >= -1e-9) & (w1 >= -1e-9) & (w2 >= -1e-9)
    z = w0 * tz[tid, 0] + w1 * tz[tid, 1] + w2 * tz[tid, 2]
    pix = (y * w + x)[inside]
    z, tid = z[inside], tid[inside]
    order = np.lexsort((-z, pix))  # per pixel, the nearest (largest z: towards the camera) first
    pix, tid = pix[order], tid[order]
    first = np.ones(pix.size, dtype=bool)
    first[1:] = pix[1:] != pix[:-1]
    out = np.zeros(h * w)
    mask = np.zeros(h * w, dtype=bool)
    out[pix[first]] = shade[tid[first]]
    mask[pix[first]] = True
    return out.reshape(h, w), mask.reshape(h, w)


def render_meshes(vertices, faces, size: Tuple[int, int] = (256, 256), view: View = "front",
                  color: Sequence[float] = (0.55, 0.65, 0.85), background: Sequence[float] = (1.0, 1.0, 1.0),
                  margin: float = 0.05, bounds: Optional[np.ndarray] = None, progress: bool = False) -> np.ndarray:
    """Render each frame of a mesh animation, flat-shaded, with one camera fitted to all frames.

    Args:
        vertices: ``(F, V, 3)`` (or ``(V, 3)``) positions, right-handed, y up.
        faces: ``(T, 3)`` int64.
        size: ``(height, width)`` in pixels.
        view: ``"front"`` (from +z), ``"side"`` (from +x), ``"back"``, ``"top"`` or ``(azimuth, elevation)``
            in degrees.
        color: RGB in [0, 1] of the surface under full light.
        background: RGB in [0, 1].
        margin: empty border as a fraction of the image.
        bounds: ``(2, 2)`` camera-space ``[[xmin, ymin], [xmax, ymax]]`` to frame instead of fitting
            (lets two animations share one scale).
        progress: show a progress bar.

    Returns:
        ``(F, H, W, 3)`` uint8 images. Light comes from the camera (Lambert, two-sided, plus ambient).
    """
    v = as_tensor(vertices, "vertices")
    if v.dim() == 2:
        v = v.unsqueeze(0)
    nv = check_shape(v, "vertices", ("F", "V", 3))["V"]
    check_finite(v, "vertices")
    f = as_tensor(faces, "faces")
    check_shape(f, "faces", ("T", 3))
    if f.numel() and (int(f.min()) < 0 or int(f.max()) >= nv):
        raise InputError(f"faces: expected indices in 0..{nv - 1}, got {int(f.min())}..{int(f.max())}")
    try:
        h, w = (int(s) for s in size)
    except (TypeError, ValueError):
        raise InputError(f"size: expected (height, width), got {size!r}") from None
    if h < 2 or w < 2:
        raise InputError(f"size: expected at least 2x2 pixels, got {size!r}")
    rot = view_rotation(view)
    cam = v.detach().cpu().double().numpy() @ rot.T  # (F,V,3)
    if bounds is None:
        bounds = camera_bounds(cam)
    bounds = np.asarray(bounds, dtype=np.float64)
    span = np.maximum(bounds[1] - bounds[0], 1e-12)
    scale = min(w * (1 - 2 * margin) / span[0], h * (1 - 2 * margin) / span[1])
    mid = 0.5 * (bounds[0] + bounds[1])
    fn = f.detach().cpu().numpy().astype(np.int64)
    col = np.asarray(color, dtype=np.float64)
    bg = np.asarray(background, dtype=np.float64)
    out = np.empty((cam.shape[0], h, w, 3), dtype=np.uint8)
    for i in tqdm(range(cam.shape[0]), desc="render", disable=not progress, leave=False):
        p = cam[i]
        px = np.stack([(p[:, 0] - mid[0]) * scale + w / 2, h / 2 - (p[:, 1] - mid[1]) * scale], axis=1)
        tri = p[fn]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        shade = 0.25 + 0.75 * np.abs(n[:, 2])  # headlight along the view axis
        img, mask = _raster(px, p[:, 2], fn, shade, h, w)
        rgb = np.where(mask[..., None], img[..., None] * col, bg)
        out[i] = np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return out


def camera_bounds(camera_vertices: np.ndarray) -> np.ndarray:
    """``[[xmin, ymin], [xmax, ymax]]`` of camera-space vertices ``(F, V, 3)`` over all frames."""
    flat = np.asarray(camera_vertices).reshape(-1, 3)
    return np.stack([flat[:, :2].min(0), flat[:, :2].max(0)])


def side_by_side(a, b, gap: int = 4, background: int = 255) -> np.ndarray:
    """Concatenate two image sequences left | right.

    Args:
        a: ``(F, H1, W1, 3)`` uint8. b: ``(F, H2, W2, 3)`` uint8 with the same ``F``; the shorter
            images are padded at the bottom.
        gap: pixels of background between them.

    Returns:
        ``(F, max(H1, H2), W1 + gap + W2, 3)`` uint8.
    """
    a, b = np.asarray(a), np.asarray(b)
    if a.ndim != 4 or b.ndim != 4 or a.shape[-1] != b.shape[-1]:
        raise InputError(f"side_by_side: expected two FxHxWxC sequences, got {a.shape} and {b.shape}")
    if a.shape[0] != b.shape[0]:
        raise InputError(f"side_by_side: expected the same number of frames, got {a.shape[0]} and {b.shape[0]}")
    h = max(a.shape[1], b.shape[1])
    out = np.full((a.shape[0], h, a.shape[2] + gap + b.shape[2], a.shape[3]), background, dtype=np.uint8)
    out[:, :a.shape[1], :a.shape[2]] = a
    out[:, :b.shape[1], a.shape[2] + gap:] = b
    return out


def stack_rows(rows, gap: int = 4, background: int = 255) -> np.ndarray:
    """Stack image sequences top to bottom (e.g. a front row over a side row).

    Args:
        rows: ``(F, Hk, Wk, 3)`` uint8 sequences with the same ``F``; narrower rows are padded right.
        gap: pixels of background between rows.

    Returns:
        ``(F, sum(Hk) + gap * (K - 1), max(Wk), 3)`` uint8.
    """
    rows = [np.asarray(r) for r in rows]
    if not rows or any(r.ndim != 4 or r.shape[0] != rows[0].shape[0] for r in rows):
        raise InputError(f"stack_rows: expected FxHxWxC sequences with one F, got {[r.shape for r in rows]}")
    w = max(r.shape[2] for r in rows)
    out = []
    for k, r in enumerate(rows):
        if k:
            out.append(np.full((r.shape[0], gap, w, r.shape[3]), background, dtype=np.uint8))
        pad = np.full((r.shape[0], r.shape[1], w - r.shape[2], r.shape[3]), background, dtype=np.uint8)
        out.append(np.concatenate([r.astype(np.uint8), pad], axis=2))
    return np.concatenate(out, axis=1)
