"""Quality triangulation of a character's silhouette (conforming Delaunay refinement, Ruppert/Chew).

The engine is our own, on top of ``scipy.spatial.Delaunay`` (BSD): the outline is simplified and
resampled, encroached boundary segments are split until every segment is a Delaunay edge, and the
circumcentres of bad triangles (small angle or too long an edge) are inserted until the quality
bound holds. Shewchuk's Triangle is not used (its licence forbids commercial use).
"""
from __future__ import annotations

import math
from typing import List, NamedTuple, Optional

import numpy as np
import torch
from scipy.spatial import cKDTree

from ..core.checks import as_tensor, check_finite, check_shape
from ..core.errors import InputError, warn

TARGET_VERTICES = 1500  # default mesh density: ~1.5k interior lattice vertices whatever the image size


class Mesh2D(NamedTuple):
    """A 2D triangle mesh.

    Convention: pixel coordinates, x right, y down. Faces are counter-clockwise as seen on screen,
    which in these coordinates means a *negative* signed area
    ``(x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0) < 0``.

    Attributes:
        vertices: ``(V, 2)`` float64 positions ``(x, y)``.
        faces: ``(T, 3)`` int64 vertex indices.
        boundary: the outline loops as int64 index tensors into ``vertices``: the outer loop first,
            then the holes.
    """

    vertices: torch.Tensor
    faces: torch.Tensor
    boundary: List[torch.Tensor]


def signed_areas(vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Signed triangle areas in the y-down convention: positive for counter-clockwise on screen.

    Args:
        vertices: ``(..., V, 2)`` positions.
        faces: ``(T, 3)`` int64.

    Returns:
        ``(..., T)`` areas, ``> 0`` for triangles counter-clockwise as seen on screen (y down).
    """
    a, b, c = (vertices[..., faces[:, i], :] for i in range(3))
    cross = (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (c[..., 0] - a[..., 0]) * (b[..., 1] - a[..., 1])
    return -0.5 * cross


# ----------------------------------------------------------------------------------------------------------------
# outlines

def _largest_component(mask: np.ndarray) -> np.ndarray:
    from scipy import ndimage
    labels, n = ndimage.label(mask)
    if n <= 1:
        return mask
    sizes = np.bincount(labels.ravel())[1:]
    keep = int(np.argmax(sizes)) + 1
    dropped = int(sizes.sum() - sizes[keep - 1])
    if dropped > 0.01 * sizes.sum():
        warn(f"mask: kept the largest of {n} separate regions; {dropped} foreground pixels of the others "
             "are not meshed")
    return labels == keep


def _loop_area(xy: np.ndarray) -> float:
    x, y = xy[:, 0], xy[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _resample_loop(xy: np.ndarray, max_edge: float) -> np.ndarray:
    """Split each segment of a closed loop into equal pieces no longer than ``max_edge``."""
    nxt = np.roll(xy, -1, axis=0)
    lengths = np.linalg.norm(nxt - xy, axis=1)
    pieces = np.maximum(1, np.ceil(lengths / max_edge - 1e-9)).astype(int)
    seg = np.repeat(np.arange(len(xy)), pieces)
    start = np.cumsum(pieces) - pieces
    t = (np.arange(pieces.sum()) - np.repeat(start, pieces)) / np.repeat(pieces, pieces)
    return xy[seg] + t[:, None] * (nxt[seg] - xy[seg])


def _outlines(mask: np.ndarray, tolerance: float, holes: bool, min_hole_area: float) -> List[np.ndarray]:
    """Outer loop then hole loops, ``(N, 2)`` x, y, simplified, without the repeated closing point."""
    from skimage import measure
    padded = np.pad(mask.astype(np.float64), 1)
    loops = []
    for c in measure.find_contours(padded, 0.5):
        xy = c[:, ::-1] - 1.0  # (row, col) -> (x, y), undo the padding
        if tolerance > 0:
            xy = measure.approximate_polygon(xy, tolerance)
        if len(xy) > 1 and np.allclose(xy[0], xy[-1]):
            xy = xy[:-1]
        loops.append(xy)
    if not loops:
        return []
    areas = [abs(_loop_area(l)) if len(l) >= 3 else 0.0 for l in loops]
    outer = int(np.argmax(areas))
    result = [loops[outer]]
    if holes:
        for i, l in enumerate(loops):
            if i != outer and len(l) >= 3 and areas[i] >= min_hole_area:
                result.append(l)
    return result


# ----------------------------------------------------------------------------------------------------------------
# geometry helpers (numpy, private)

def _inside(points: np.ndarray, loops: List[np.ndarray]) -> np.ndarray:
    """Even-odd point-in-polygon over all loops."""
    from matplotlib.path import Path
    inside = np.zeros(len(points), dtype=bool)
    for loop in loops:
        inside ^= Path(loop).contains_points(points)
    return inside


def _circumcentres(p: np.ndarray) -> np.ndarray:
    a, b, c = p[:, 0], p[:, 1], p[:, 2]
    bx, by = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    cx, cy = c[:, 0] - a[:, 0], c[:, 1] - a[:, 1]
    d = 2.0 * (bx * cy - by * cx)
    d = np.where(np.abs(d) < 1e-300, 1e-300, d)
    ux = (cy * (bx * bx + by * by) - by * (cx * cx + cy * cy)) / d
    uy = (bx * (cx * cx + cy * cy) - cx * (bx * bx + by * by)) / d
    return a + np.stack([ux, uy], axis=1)


def _min_angles_and_edges(p: np.ndarray):
    e = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 1], p[:, 0] - p[:, 2]], axis=1)  # (T, 3, 2)
    l = np.linalg.norm(e, axis=2)
    ang = []
    for i in range(3):  # angle at vertex i, between edges i (outgoing) and i-1 (incoming, reversed)
        u, v = e[:, i], -e[:, i - 1]
        cos = (u * v).sum(1) / np.maximum(l[:, i] * l[:, i - 1], 1e-300)
        ang.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    return np.min(np.stack(ang, 1), axis=1), l.max(axis=1)


def _encroached(points: np.ndarray, pts: np.ndarray, segs: np.ndarray, chunk: int = 2048) -> np.ndarray:
    """Boolean ``(len(segs),)``: segment whose diametral circle strictly contains one of ``points``."""
    out = np.zeros(len(segs), dtype=bool)
    if len(points) == 0 or len(segs) == 0:
        return out
    a, b = pts[segs[:, 0]], pts[segs[:, 1]]
    mid, r2 = 0.5 * (a + b), 0.25 * ((b - a) ** 2).sum(1)
    for s in range(0, len(points), chunk):
        q = points[s:s + chunk]
        d2 = ((q[:, None, :] - mid[None]) ** 2).sum(-1)
        out |= (d2 < r2[None] * (1 - 1e-9)).any(0)
    return out


def _segment_encroached_by(points: np.ndarray, pts: np.ndarray, segs: np.ndarray, chunk: int = 512) -> np.ndarray:
    """Boolean ``(len(points), len(segs))`` encroachment table (only used for small candidate sets)."""
    a, b = pts[segs[:, 0]], pts[segs[:, 1]]
    mid, r2 = 0.5 * (a + b), 0.25 * ((b - a) ** 2).sum(1)
    d2 = ((points[:, None, :] - mid[None]) ** 2).sum(-1)
    return d2 < r2[None] * (1 - 1e-9)


def _has_edges(faces: np.ndarray, segs: np.ndarray, n: int) -> np.ndarray:
    """Boolean ``(len(segs),)``: whether each segment is an edge of the triangulation."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.sort(e, 1)
    keys = np.unique(e[:, 0].astype(np.int64) * n + e[:, 1])
    s = np.sort(segs, 1)
    return np.isin(s[:, 0].astype(np.int64) * n + s[:, 1], keys)


def _lattice(loops: List[np.ndarray], h: float) -> np.ndarray:
    """Triangular lattice points of spacing ``h`` inside the outline, at least ``0.6 h`` from it."""
    allpts = np.concatenate(loops)
    lo, hi = allpts.min(0), allpts.max(0)
    ys = np.arange(lo[1] + 0.5 * h, hi[1], h * math.sqrt(3) / 2)
    xs = np.arange(lo[0] + 0.5 * h, hi[0] + h, h)
    gx, gy = np.meshgrid(xs, ys)
    gx = gx + (np.arange(len(ys))[:, None] % 2) * 0.5 * h
    grid = np.stack([gx.ravel(), gy.ravel()], 1)
    grid = grid[_inside(grid, loops)]
    if len(grid) == 0:
        return grid
    dense = np.concatenate([_resample_loop(l, 0.25 * h) for l in loops])
    dist, _ = cKDTree(dense).query(grid)
    return grid[dist > 0.6 * h]


# ----------------------------------------------------------------------------------------------------------------

def triangulate_silhouette(mask, *, tolerance: float = 1.0, max_edge: Optional[float] = None,
                           min_angle: float = 25.0, holes: bool = True, points=None,
                           max_rounds: int = 60) -> Mesh2D:
    """Triangulate the inside of a silhouette with a minimum-angle quality bound.

    The largest connected region of ``mask`` is outlined (outer loop and, with ``holes``, its holes),
    simplified by Douglas-Peucker to ``tolerance`` pixels, resampled to ``max_edge``, filled with a
    triangular lattice of spacing ``max_edge``, and refined (conforming Delaunay: encroached
    boundary segments split, circumcentres of triangles whose smallest angle is below
    ``min_angle`` or whose longest edge exceeds ``1.5 max_edge`` inserted).

    Args:
        mask: ``(H, W)`` bool (or 0/1) silhouette, True inside.
        tolerance: outline simplification tolerance in pixels; 0 keeps the pixel outline.
        max_edge: target edge length in pixels; default ``sqrt(area / (0.866 * 1500))`` (about 1.5k
            interior vertices whatever the size), at least 2 px.
        min_angle: smallest angle wanted, degrees (Ruppert's guarantee holds up to ~20.7; up to ~33
            usually works; corners of the outline sharper than this are left alone).
        holes: respect holes of the silhouette (else they are filled).
        points: optional ``(P, 2)`` extra points (x, y) inserted as vertices, e.g. key-points; they
            must lie inside the silhouette.
        max_rounds: cap on refinement rounds (a RetargetWarning says if the bound was not reached).

    Returns:
        :class:`Mesh2D`; inserted ``points`` are vertices ``0..P-1`` in the order given.

    Convention: pixel coordinates, x right, y down, pixel ``(row i, column j)`` centred at
    ``(x=j, y=i)``; faces counter-clockwise on screen (negative cross product, see :class:`Mesh2D`).

    Raises:
        InputError: empty mask, an outline left with fewer than three points, a point outside.
    """
    m = as_tensor(mask, "mask")
    check_shape(m, "mask", ("H", "W"))
    m = m.detach().cpu().numpy().astype(bool)
    if tolerance < 0 or not math.isfinite(tolerance):
        raise InputError(f"tolerance: expected a finite value >= 0, got {tolerance!r}")
    if max_edge is not None and not (max_edge > 0 and math.isfinite(max_edge)):
        raise InputError(f"max_edge: expected a finite value > 0, got {max_edge!r}")
    if not 0 < min_angle < 35:
        raise InputError(f"min_angle: expected a value in (0, 35) degrees (refinement does not terminate above), "
                         f"got {min_angle!r}")
    if not m.any():
        raise InputError(f"mask: expected a silhouette (some True pixels), got an empty mask of shape {m.shape}")
    m = _largest_component(m)
    if not holes:
        from scipy import ndimage
        m = ndimage.binary_fill_holes(m)
    area_px = float(m.sum())
    h = float(max_edge) if max_edge is not None else max(2.0, math.sqrt(area_px / (0.866 * TARGET_VERTICES)))

    loops = _outlines(m, tolerance, holes, min_hole_area=max(4.0, 0.5 * h * h))
    if not loops or len(loops[0]) < 3 or abs(_loop_area(loops[0])) < 1e-9:
        n = 0 if not loops else len(loops[0])
        raise InputError(f"mask: the outline simplified with tolerance={tolerance} has {n} points; at least 3 "
                         "(enclosing an area) are needed (lower tolerance or use a larger silhouette)")

    extra = np.zeros((0, 2))
    if points is not None:
        pt = as_tensor(points, "points", dtype=torch.float64)
        check_shape(pt, "points", ("P", 2))
        check_finite(pt, "points")
        extra = pt.cpu().numpy()
        inside = _inside(extra, loops)
        if not inside.all():
            i = int(np.nonzero(~inside)[0][0])
            raise InputError(f"points[{i}]: expected inside the silhouette, got {extra[i].tolist()} (outside the "
                             "meshed outline)")
        if len(extra) > 1:
            d = np.linalg.norm(extra[:, None] - extra[None], axis=-1) + np.eye(len(extra)) * 1e9
            if d.min() < 1e-6:
                i, j = np.unravel_index(np.argmin(d), d.shape)
                raise InputError(f"points: points {i} and {j} coincide ({extra[i].tolist()})")

    # points: extra first (so they keep indices 0..P-1), then loops, then lattice
    loops = [_resample_loop(l, h) for l in loops]
    pts_list = [extra]
    segs, loop_ids = [], []
    offset = len(extra)
    for li, l in enumerate(loops):
        idx = np.arange(offset, offset + len(l))
        segs.append(np.stack([idx, np.roll(idx, -1)], 1))
        loop_ids.append(np.full(len(l), li))
        pts_list.append(l)
        offset += len(l)
    lattice = _lattice(loops, h)
    if len(extra) and len(lattice):  # keep lattice points off the extra points
        d, _ = cKDTree(extra).query(lattice)
        lattice = lattice[d > 0.5 * h]
    pts_list.append(lattice)
    pts = np.concatenate(pts_list)
    segs = np.concatenate(segs)
    polys = loops  # the polygon for inside tests (fixed: segment splits stay on it)

    from scipy.spatial import Delaunay

    def split_segments(segs, pts, which):
        mids = 0.5 * (pts[segs[which, 0]] + pts[segs[which, 1]])
        new_idx = np.arange(len(pts), len(pts) + len(mids))
        pts = np.concatenate([pts, mids])
        keep = segs[~which]
        a = np.stack([segs[which, 0], new_idx], 1)
        b = np.stack([new_idx, segs[which, 1]], 1)
        return np.concatenate([keep, a, b]), pts

    reached = False
    min_len = 0.02 * h
    for _ in range(max_rounds):
        # 1. conforming: no point inside any segment's diametral circle
        for _inner in range(50):
            free = ~np.isin(np.arange(len(pts)), segs.ravel())
            enc = _encroached(pts[free], pts, segs)
            # a segment is also encroached by its neighbours' far ends at sharp corners; ignore tiny ones
            seglen = np.linalg.norm(pts[segs[:, 1]] - pts[segs[:, 0]], axis=1)
            enc &= seglen > min_len
            if not enc.any():
                # segments can still be missing where other outline vertices encroach (thin parts)
                faces = Delaunay(pts).simplices
                enc = ~_has_edges(faces, segs, len(pts)) & (seglen > min_len)
                if not enc.any():
                    break
            segs, pts = split_segments(segs, pts, enc)
        faces = Delaunay(pts).simplices
        p = pts[faces]
        cen = p.mean(1)
        keep = _inside(cen, polys)
        area2 = np.abs((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1])
                       - (p[:, 2, 0] - p[:, 0, 0]) * (p[:, 1, 1] - p[:, 0, 1]))
        keep &= area2 > 1e-10 * h * h
        faces = faces[keep]
        p = pts[faces]
        ang, longest = _min_angles_and_edges(p)
        # a triangle with two outline edges meeting at a sharp input corner can't be improved
        on_seg = np.isin(faces, segs.ravel()).sum(1)
        bad = ((ang < min_angle) | (longest > 1.5 * h)) & ~((on_seg == 3) & (ang < min_angle))
        bad &= longest > 4 * min_len
        if not bad.any():
            reached = True
            break
        cc = _circumcentres(p[bad])
        ok = _inside(cc, polys)
        order = np.argsort(ang[bad][ok])
        cc = cc[ok][order]
        if len(cc) == 0:
            break
        # greedy thinning so that nearby circumcentres are not inserted together
        tree = cKDTree(cc)
        taken = np.zeros(len(cc), dtype=bool)
        blocked = np.zeros(len(cc), dtype=bool)
        rad = 0.5 * np.min(longest[bad][ok][order])
        for i in range(len(cc)):
            if blocked[i]:
                continue
            taken[i] = True
            for j in tree.query_ball_point(cc[i], max(rad, 0.3 * h)):
                blocked[j] = True
        cc = cc[taken]
        table = _segment_encroached_by(cc, pts, segs) if len(cc) * len(segs) < 5e7 else None
        if table is not None and table.any():
            enc_seg = table.any(0)
            cc = cc[~table.any(1)]
            segs, pts = split_segments(segs, pts, enc_seg)
        pts = np.concatenate([pts, cc])
    if not reached:
        warn(f"triangulate_silhouette: the quality bound (min_angle={min_angle}) was not reached everywhere "
             f"in {max_rounds} rounds; some triangles are worse")

    # final: drop unused points, reindex, orient counter-clockwise on screen
    used = np.zeros(len(pts), dtype=bool)
    used[faces.ravel()] = True
    used[: len(extra)] = True
    if not used[: len(extra)].all() or not np.isin(np.arange(len(extra)), faces.ravel()).all():
        missing = [i for i in range(len(extra)) if i not in set(faces.ravel().tolist())]
        raise InputError(f"points{missing}: expected inside the silhouette's mesh, but no triangle uses them "
                         "(too close to the outline?)")
    remap = -np.ones(len(pts), dtype=np.int64)
    remap[used] = np.arange(used.sum())
    verts = pts[used]
    faces = remap[faces]
    seg_loops = _chain_loops(remap[segs], verts)
    v_t = torch.from_numpy(verts.astype(np.float64))
    f_t = torch.from_numpy(faces.astype(np.int64))
    neg = signed_areas(v_t, f_t) < 0
    f_t[neg] = f_t[neg][:, [0, 2, 1]]
    if f_t.shape[0] == 0:
        raise InputError("mask: the silhouette is too thin to triangulate (no triangle inside the outline)")
    return Mesh2D(v_t, f_t, [torch.from_numpy(l) for l in seg_loops])


def _chain_loops(segs: np.ndarray, verts: np.ndarray) -> List[np.ndarray]:
    """Order directed segments into closed loops; the loop enclosing the largest area (outer) first."""
    nxt = {int(a): int(b) for a, b in segs}
    seen, loops = set(), []
    for start in nxt:
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        loops.append(np.array(loop, dtype=np.int64))
    loops.sort(key=lambda l: -abs(_loop_area(verts[l])))
    return loops
