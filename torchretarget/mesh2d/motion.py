"""Motion mapping: the source key-points' motion, scaled to the target, drives the target's handles."""
from __future__ import annotations

from typing import List, Mapping, Optional, Sequence, Tuple

import torch

from ..core.checks import as_tensor, check_finite, check_shape
from ..core.errors import InputError
from ..core.skeleton import index_order


COMPOSITE_MIN_RATIO = 0.7  # a bone spanning an unmarked bend shortens at most to 70 % (a knee bent about 90 degrees)



def _source_keypoints(source_keypoints):
    """The source key-points as a floating ``(F, K, 2)`` tensor (checked), with F and K."""
    src = as_tensor(source_keypoints, "source_keypoints")
    if not src.is_floating_point():
        src = src.to(torch.float64)
    F, K = check_shape(src, "source_keypoints", ("F", "K", 2)).values()
    check_finite(src, "source_keypoints")
    return src, F, K

def _diagonal(p: torch.Tensor) -> float:
    return float((p.max(0).values - p.min(0).values).norm())


def motion_scale(source_rest, target_rest) -> float:
    """Source-to-target scale: the ratio of the key-point sets' bounding-box diagonals.

    Args:
        source_rest: ``(K, 2)`` source key-points at frame 0.
        target_rest: ``(K, 2)`` target key-points at rest.
    """
    s, t = _diagonal(torch.as_tensor(source_rest)), _diagonal(torch.as_tensor(target_rest))
    if s <= 0:
        raise InputError("source key-points: all at one place at frame 0; cannot measure their extent to scale "
                         "the motion (give target.motion_scale)")
    return t / s


def map_motion(source_keypoints, target_keypoints, *, scale: Optional[float] = None, pose=None) -> torch.Tensor:
    """Target handle paths from source key-point paths.

    ``target[f] = start + scale * (source[f] - source[0])``, with ``start`` the target key-points at
    rest, or the user's first-frame ``pose`` when given (the paper lets the user pose the target at
    frame 0 to match the source; the motion is then applied from that pose).

    Args:
        source_keypoints: ``(F, K, 2)`` tracked source key-points.
        target_keypoints: ``(K, 2)`` the same key-points on the target at rest.
        scale: source-to-target scale; default :func:`motion_scale` (ratio of the key-point sets'
            bounding-box diagonals, source frame 0 vs target rest).
        pose: optional ``(K, 2)`` target handle positions at frame 0.

    Returns:
        ``(F, K, 2)`` target handle positions; frame 0 equals ``pose`` (or the rest key-points).

    Convention: pixel coordinates, x right, y down (source and target each in their own image).
    """
    src, F, K = _source_keypoints(source_keypoints)
    tgt = as_tensor(target_keypoints, "target_keypoints", dtype=src.dtype)
    check_shape(tgt, "target_keypoints", (K, 2))
    check_finite(tgt, "target_keypoints")
    start = tgt
    if pose is not None:
        start = as_tensor(pose, "pose", dtype=src.dtype)
        check_shape(start, "pose", (K, 2))
        check_finite(start, "pose")
    if scale is None:
        scale = motion_scale(src[0], tgt)
    elif not (scale > 0):
        raise InputError(f"scale: expected a positive number, got {scale!r}")
    return start[None] + scale * (src - src[:1])


def skeleton_parents(names: Sequence[str], parents: Mapping[str, Optional[str]],
                     positions: Optional[Mapping[str, Sequence[float]]] = None) -> List[int]:
    """Parent index of each key-point in ``names``: its nearest ancestor in ``parents`` that is a key-point.

    A skeleton usually has more joints than the key-points a clip marks (elbows, knees...): a hand's bone
    then runs to the nearest marked ancestor. An ancestor that is not marked but lies where a marked
    key-point lies (AnimatedDrawings' ``root`` on the ``hip``) counts as that key-point. Key-points
    without a marked ancestor are roots (``-1``).

    Args:
        names: the key-points, in order.
        parents: joint name -> parent name (None for the root), every key-point included.
        positions: optional joint name -> (x, y) rest positions (to recognise coincident joints).

    Raises:
        InputError: a key-point missing from ``parents``, or a cycle.
    """
    return [p for p, _ in _chains(names, parents, positions)]


def _chains(names, parents, positions) -> List[Tuple[int, List[str]]]:
    """Per key-point: (parent key-point index or -1, the unmarked joints between them, parent side first)."""
    index = {n: i for i, n in enumerate(names)}
    at = {}
    if positions is not None:
        for n in names:
            if n in positions:
                at.setdefault(tuple(float(v) for v in positions[n]), n)
    out = []
    for n in names:
        if n not in parents:
            raise InputError(f"skeleton: key-point {n!r} has no entry (joints: {', '.join(parents)})")
        p, seen, between = parents[n], {n}, []
        while p is not None and p not in index:
            if p in seen or p not in parents:
                raise InputError(f"skeleton: the parents of {n!r} form a cycle or name an unknown joint {p!r}")
            twin = at.get(tuple(float(v) for v in positions[p])) if positions is not None and p in positions else None
            if twin is not None and twin != n:
                p = twin
                break
            seen.add(p)
            between.append(p)
            p = parents[p]
        out.append((-1 if p is None else index[p], between[::-1] if p is not None else []))
    return out


def chain_reach(names: Sequence[str], parents: Mapping[str, Optional[str]],
                positions: Mapping[str, Sequence[float]]) -> List[Optional[float]]:
    """Per key-point: for a bone that spans unmarked joints, the chain's straight length over its rest
    length (how far it can extend, >= 1); None for a plain bone or a root."""
    out: List[Optional[float]] = []
    for i, (p, between) in enumerate(_chains(names, parents, positions)):
        if p < 0 or not between or any(b not in positions for b in between):
            out.append(None)
            continue
        pts = [torch.tensor([float(v) for v in positions[n]], dtype=torch.float64)
               for n in [names[p]] + between + [names[i]]]
        straight = sum(float((b - a).norm()) for a, b in zip(pts, pts[1:]))
        d = float((pts[-1] - pts[0]).norm())
        out.append(max(1.0, straight / d) if d > 0 else None)
    return out


def _angle(v: torch.Tensor) -> torch.Tensor:
    return torch.atan2(v[..., 1], v[..., 0])


def map_skeleton_motion(source_keypoints, target_keypoints, parents: Sequence[int], *,
                        scale: Optional[float] = None, pose=None,
                        stretch: Optional[Tuple[float, float]] = None,
                        reach: Optional[Sequence[Optional[float]]] = None) -> torch.Tensor:
    """Target handle paths that take the source bones' rotations and keep the target's bone lengths.

    As AnimatedDrawings retargets BVH: each target bone (key-point and its parent) turns by the angle its
    source bone turned since frame 0, keeping its own rest length, and the roots follow the source roots'
    displacement scaled to the target (:func:`map_motion`). With ``stretch = (lo, hi)`` a bone's length
    also follows the source bone's length ratio to frame 0, clamped to ``[lo, hi]`` (squash and stretch).
    A bone that has no direction in the source (coincident key-points) turns with its parent. A bone
    that spans unmarked joints (hip to foot past the knee: ``reach`` given, from :func:`chain_reach`) can
    bend there, so its length follows the source bone's ratio, clamped to ``[COMPOSITE_MIN_RATIO, reach]``.

    Args:
        source_keypoints: ``(F, K, 2)`` tracked source key-points.
        target_keypoints: ``(K, 2)`` the same key-points on the target at rest.
        parents: ``(K,)`` parent index of each key-point, ``-1`` for a root (:func:`skeleton_parents`).
        scale: source-to-target scale of the roots' motion; default :func:`motion_scale`.
        pose: optional ``(K, 2)`` target pose at frame 0 (the bones' lengths and directions are the pose's).
        stretch: optional ``(lo, hi)`` with ``0 < lo <= 1 <= hi``.
        reach: optional ``(K,)``: None for a plain bone, the straight-chain ratio for a spanning one.

    Returns:
        ``(F, K, 2)``; frame 0 equals ``pose`` (or the rest key-points).

    Convention: pixel coordinates, x right, y down (source and target each in their own image).
    """
    src, F, K = _source_keypoints(source_keypoints)
    par = [int(p) for p in parents]
    if len(par) != K or any(p < -1 or p >= K or p == i for i, p in enumerate(par)):
        raise InputError(f"parents: expected {K} indices in [-1, {K}) (no joint its own parent), got {par}")
    if stretch is not None:
        lo, hi = (float(s) for s in stretch)
        if not (0 < lo <= 1 <= hi):
            raise InputError(f"stretch: expected (lo, hi) with 0 < lo <= 1 <= hi, got {tuple(stretch)}")
    displaced = map_motion(src, target_keypoints, scale=scale, pose=pose)  # validates the rest; roots use it
    start = displaced[0]
    order = index_order(par, "parents", what="key-point")
    out = displaced.clone()
    turn = torch.zeros(F, K, dtype=src.dtype, device=src.device)  # each bone's rotation since frame 0
    eps = 1e-9 * max(1.0, float(src[0].abs().max()))
    for i in order:
        p = par[i]
        if p < 0:
            continue
        bone = src[:, i] - src[:, p]  # (F, 2)
        length = bone.norm(dim=-1)
        ok = (length > eps) & (length[0] > eps)
        th = torch.where(ok, _angle(bone) - _angle(bone[:1]), turn[:, p])
        turn[:, i] = th
        rest_bone = start[i] - start[p]
        c, s = torch.cos(th), torch.sin(th)
        b = torch.stack([c * rest_bone[0] - s * rest_bone[1], s * rest_bone[0] + c * rest_bone[1]], -1)
        ratio = torch.where(ok, length / length[0].clamp_min(eps), torch.ones_like(length))
        if reach is not None and reach[i] is not None:
            b = b * ratio.clamp(COMPOSITE_MIN_RATIO, float(reach[i]))[:, None]
        elif stretch is not None:
            b = b * ratio.clamp(lo, hi)[:, None]
        out[:, i] = out[:, p] + b
    return out


def bone_report(paths, parents: Sequence[int], source_keypoints=None,
                spanning: Optional[Sequence[bool]] = None) -> dict:
    """Bone-length ratios to frame 0 (min, max) and, with the source, the bones' angle error (degrees).

    Bones flagged in ``spanning`` (those that pass unmarked joints, which may bend) are reported apart,
    as ``chain_length_ratio_min`` / ``_max``.

    Args:
        paths: ``(F, K, 2)`` target handle paths.
        parents: ``(K,)`` parent indices (``-1`` roots).
        source_keypoints: optional ``(F, K, 2)``: each target bone's rotation since frame 0 is compared
            with its source bone's (bones without a source direction are skipped).
    """
    bones = [(i, p) for i, p in enumerate(parents) if p >= 0]
    if not bones:
        return {}
    P = torch.as_tensor(paths, dtype=torch.float64)
    tb = torch.stack([P[:, i] - P[:, p] for i, p in bones], 1)  # (F, nb, 2)
    tl = tb.norm(dim=-1)
    live = tl[0] > 0
    ratio = tl[:, live] / tl[0, live]
    span = torch.tensor([bool(spanning[i]) if spanning is not None else False for i, _ in bones])[live]
    out = {}
    for key, sel in (("bone", ~span), ("chain", span)):
        if bool(sel.any()):
            out[f"{key}_length_ratio_min"] = float(ratio[:, sel].min())
            out[f"{key}_length_ratio_max"] = float(ratio[:, sel].max())
    if source_keypoints is not None:
        S = torch.as_tensor(source_keypoints, dtype=torch.float64)
        sb = torch.stack([S[:, i] - S[:, p] for i, p in bones], 1)
        ok = (sb.norm(dim=-1) > 0).all(0) & live
        if ok.any():
            d = (_angle(tb[:, ok]) - _angle(tb[:1, ok])) - (_angle(sb[:, ok]) - _angle(sb[:1, ok]))
            d = torch.rad2deg(torch.atan2(torch.sin(d), torch.cos(d))).abs()
            out["bone_angle_error_deg_mean"] = float(d.mean())
            out["bone_angle_error_deg_max"] = float(d.max())
    return out


def skeleton_layers(rest_vertices, faces, keypoints, parents: Sequence[int],
                    depth: Optional[Mapping[int, float]] = None) -> torch.Tensor:
    """``(T,)`` per-triangle drawing order from the key-point chains: a triangle belongs to its nearest bone
    (segment from a key-point's parent to it), and a bone's depth is its key-point's number of bones from
    the root, so hands and feet are drawn over forearms and shins, and limbs over the trunk.

    Args:
        rest_vertices: ``(V, 2)``; faces ``(T, 3)``; keypoints ``(K, 2)`` at rest; parents ``(K,)`` (``-1`` roots).
        depth: optional key-point index -> depth for the triangles of the bone ending there (overrides).
    """
    rest = torch.as_tensor(rest_vertices, dtype=torch.float64)
    kp = torch.as_tensor(keypoints, dtype=torch.float64)
    cen = rest[torch.as_tensor(faces, dtype=torch.int64)].mean(1)  # (T, 2)
    K = kp.shape[0]
    level = []
    for i in range(K):
        n, p = 0, parents[i]
        while p >= 0 and n <= K:
            n, p = n + 1, parents[p]
        level.append(float(n))
    a = torch.stack([kp[parents[i]] if parents[i] >= 0 else kp[i] for i in range(K)])  # (K, 2) bone starts
    d = kp - a
    t = (((cen[:, None] - a[None]) * d[None]).sum(-1) / (d * d).sum(-1).clamp_min(1e-12)[None]).clamp(0, 1)
    dist = (cen[:, None] - a[None] - t[..., None] * d[None]).norm(dim=-1)  # (T, K)
    nearest = dist.argmin(1)
    lv = torch.tensor(level, dtype=torch.float64)
    for i, v in (depth or {}).items():
        lv[i] = float(v)
    return lv[nearest]
