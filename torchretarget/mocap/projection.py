"""Motion capture projected onto a drawing's plane: 3D joint positions in, 2D handle positions out.

A drawn character is a picture, so a BVH clip reaches it through a projection. What is projected are
*bone directions*, not positions: the character keeps its own proportions. Each character bone
``parent(k) -> k`` follows the BVH segment ``source[parent(k)] -> source[k]`` (the nearest mapped
ancestor when the parent has no BVH joint):

1. The skeleton is expressed in its own body frame each frame (:func:`body_frames`): ``left`` (from
   the right joints to the left ones, perpendicular to ``up``), ``up``, ``forward = left x up``, so
   a performer who turns is still seen from the front (as AnimatedDrawings does).
2. Each bone is projected on the plane of its group: ``frontal`` (image x = the performer's left, so
   a character facing the viewer moves its left hand on the right of the picture), ``sagittal``
   (image x = forward), or ``pca``: of the two, the one that keeps the most of the group's motion over
   the clip (:func:`choose_plane`, AnimatedDrawings' ``bvh_projection_bodypart_groups``). Image y = -up.
3. The drawn bone turns with its projected BVH segment: ``reference='absolute'`` (the task's default):
   to the segment's own direction (AnimatedDrawings' choice: the mocap's pose, the drawn pose is lost);
   ``'rest'``: by the segment's rotation since the BVH's rest pose (the drawing is taken to be drawn in
   that pose: a side-view quadruped keeps its horizontal body); ``'first_frame'``: by its rotation since
   the clip's first frame, so frame 0 is the drawing as drawn.
   Where the projected segment is shorter than ``hold_below`` of its 3D length (the bone points at
   the viewer), its direction is not defined: the last defined one is held (before any: the drawn one).
4. Lengths are the drawing's; with ``foreshortening`` a bone's drawn length is its rest length times
   the projected-to-3D length ratio (at least ``min_length``).
5. The root moves in the plane by the root joint's projected displacement times ``scale`` (pixels per
   BVH unit: the character's hip height over the BVH's, :func:`hip_height_scale`), and with ``ground``
   no frame puts a handle below the first frame's lowest one (the whole frame is lifted).

Convention: 3D in the BVH file's units; 2D in the drawing's pixels, x right, y down.
"""
from __future__ import annotations

from typing import List, NamedTuple, Optional, Sequence

import torch

from ..core.checks import as_tensor, check_finite, check_shape
from ..core.errors import InputError
from ..core.skeleton import index_order

__all__ = ["METHODS", "REFERENCES", "Projection", "axis_vector", "body_frames", "choose_plane", "detect_up",
           "hip_height_scale", "project_motion", "project_points"]

METHODS = ("frontal", "sagittal", "pca")
REFERENCES = ("first_frame", "rest", "absolute")
_AXES = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0), "+z": (0, 0, 1), "-z": (0, 0, -1)}


class Projection(NamedTuple):
    """What :func:`project_motion` returns.

    ``handles`` ``(F, K, 2)`` character joint positions per frame (drawing pixels, y down); ``planes``
    ``(K,)`` the plane each joint's bone was projected on ('frontal' / 'sagittal'; the root's is the root
    motion's); ``length_ratio`` ``(F, K)`` drawn over rest bone length (1 without foreshortening, 0 for
    joints without a bone); ``held`` ``(F, K)`` bool, frames where a bone's direction was held;
    ``lift`` ``(F,)`` pixels each frame was raised by the ground line; ``skeleton`` ``(F, K, 2)`` the
    projected BVH joints in the same pixels (before the ground clamp); ``local`` ``(F, J, 3)`` every BVH
    joint in body coordinates (left, up, forward) relative to the root's BVH joint.
    """

    handles: torch.Tensor
    planes: List[str]
    length_ratio: torch.Tensor
    held: torch.Tensor
    lift: torch.Tensor
    skeleton: torch.Tensor
    local: torch.Tensor


def axis_vector(up: str) -> torch.Tensor:
    """``"+y"`` -> ``(0, 1, 0)`` float64."""
    if up not in _AXES:
        raise InputError(f"up: expected one of {', '.join(_AXES)}, got {up!r}")
    return torch.tensor(_AXES[up], dtype=torch.float64)


def detect_up(rest_positions, root: int, feet: Sequence[int]) -> str:
    """The world axis nearest to the direction from the feet to the root in the rest pose (``"+y"``...).

    Raises:
        InputError: no feet given, or the feet at the root's height.
    """
    p = as_tensor(rest_positions, "rest_positions", dtype=torch.float64)
    if not len(feet):
        raise InputError("up: cannot detect the up axis without feet (set it, e.g. up: '+y')")
    v = p[root] - p[list(feet)].mean(0)
    if float(v.norm()) <= 1e-12:
        raise InputError("up: cannot detect the up axis: the feet are at the root (set it, e.g. up: '+y')")
    i = int(v.abs().argmax())
    return ("+" if float(v[i]) > 0 else "-") + "xyz"[i]


def body_frames(positions, up, left: Sequence[int] = (), right: Sequence[int] = (),
                facing: str = "frame") -> torch.Tensor:
    """``(F, 3, 3)`` rotations from world to body coordinates, rows ``left``, ``up``, ``forward``.

    Args:
        positions: ``(F, J, 3)`` joint positions.
        up: ``(3,)`` the world's up direction.
        left, right: indices of paired joints (left shoulder, right shoulder...): ``left`` points from the
            right ones to the left ones (their mean, made perpendicular to ``up``); without pairs, the world
            axis after ``up`` (x, then z).
        facing: ``"frame"``: each frame's own heading; ``"first_frame"``: the first frame's for all.
    """
    P = as_tensor(positions, "positions", dtype=torch.float64)
    F_ = check_shape(P, "positions", ("F", "J", 3))["F"]
    u = as_tensor(up, "up", dtype=torch.float64)
    u = u / u.norm()
    if len(left):
        lv = (P[:, list(left)] - P[:, list(right)]).mean(1)  # (F, 3)
    else:
        lv = torch.eye(3, dtype=torch.float64)[0 if abs(float(u[0])) < 0.9 else 2].expand(F_, 3)
    if facing == "first_frame":
        lv = lv[:1].expand(F_, 3)
    elif facing != "frame":
        raise InputError(f"facing: expected 'frame' or 'first_frame', got {facing!r}")
    lv = lv - (lv @ u)[:, None] * u
    n = lv.norm(dim=-1, keepdim=True)
    bad = n[:, 0] <= 1e-9
    if bool(bad.all()):
        raise InputError("left/right: the paired joints lie along the up axis in every frame; no heading")
    if bool(bad.any()):  # a degenerate frame takes the previous good heading
        idx = torch.where(bad, torch.full_like(bad, -1, dtype=torch.int64), torch.arange(F_)).cummax(0).values
        idx = torch.where(idx < 0, int(torch.nonzero(~bad)[0]), idx)
        lv, n = lv[idx], n[idx]
    lv = lv / n
    fw = torch.linalg.cross(lv, u.expand_as(lv))
    return torch.stack([lv, u.expand_as(lv), fw], 1)


def choose_plane(local) -> str:
    """``"frontal"`` or ``"sagittal"``: the body plane that keeps more of the motion of ``local``
    ``(F, n, 3)`` (body coordinates: left, up, forward), i.e. the one whose normal sees less of it.

    The motion is each joint's trajectory about its own mean over the clip: the skeleton's shape (the
    left and right hands apart) is not motion, so a walk's swing picks the sagittal plane, a jumping
    jack's the frontal one."""
    x = as_tensor(local, "local", dtype=torch.float64)
    x = (x - x.mean(0, keepdim=True)).reshape(-1, 3)
    var = (x * x).mean(0)
    return "frontal" if float(var[2]) <= float(var[0]) else "sagittal"


def project_points(local, plane: str) -> torch.Tensor:
    """Body coordinates ``(..., 3)`` -> image coordinates ``(..., 2)`` (x right, y down) on ``plane``."""
    if plane == "frontal":
        return torch.stack([local[..., 0], -local[..., 1]], -1)
    if plane == "sagittal":
        return torch.stack([local[..., 2], -local[..., 1]], -1)
    raise InputError(f"plane: expected 'frontal' or 'sagittal', got {plane!r}")


def hip_height_scale(char_rest, char_parents: Sequence[int], bvh_frame0, source: Sequence[int], up) -> float:
    """Pixels per BVH unit: the character's hip height over the BVH's, in the first frame.

    The character's feet are its leaf joints below the root in the drawing (y down) that have a BVH joint;
    its hip height is the lowest foot's depth below the root; the BVH's is the root's height above its
    lowest mapped foot along ``up``. Where either is not positive (no legs), the ratio of the mapped
    bones' total lengths.
    """
    rest = as_tensor(char_rest, "char_rest", dtype=torch.float64)
    P0 = as_tensor(bvh_frame0, "bvh_frame0", dtype=torch.float64)
    u = as_tensor(up, "up", dtype=torch.float64)
    K = rest.shape[0]
    root = [k for k in range(K) if char_parents[k] < 0][0]
    has_child = set(p for p in char_parents if p >= 0)
    feet = [k for k in range(K) if k not in has_child and source[k] >= 0 and float(rest[k, 1]) > float(rest[root, 1])]
    if feet and source[root] >= 0:
        ch = float(rest[feet, 1].max() - rest[root, 1])
        bh = float(((P0[source[root]][None] - P0[[source[k] for k in feet]]) @ (u / u.norm())).max())
        if ch > 0 and bh > 0:
            return ch / bh
    cl = bl = 0.0
    for k in range(K):
        p = char_parents[k]
        if p >= 0 and source[k] >= 0 and source[p] >= 0:
            cl += float((rest[k] - rest[p]).norm())
            bl += float((P0[source[k]] - P0[source[p]]).norm())
    if cl > 0 and bl > 0:
        return cl / bl
    raise InputError("mapping: cannot scale the motion to the character: no mapped bone has a length")


def _angle(v: torch.Tensor) -> torch.Tensor:
    return torch.atan2(v[..., 1], v[..., 0])


def _held_angles(d: torch.Tensor, valid: torch.Tensor, fallback: float) -> tuple:
    """Angles of ``d (F, 2)`` where ``valid``, else the last valid one (before any: ``fallback``)."""
    F_ = d.shape[0]
    idx = torch.where(valid, torch.arange(F_), torch.full((F_,), -1, dtype=torch.int64)).cummax(0).values
    a = _angle(d)
    out = torch.where(idx >= 0, a[idx.clamp_min(0)], torch.full_like(a, fallback))
    return out, ~valid


def project_motion(positions, char_rest, char_parents: Sequence[int], source: Sequence[int], *,
                   planes: Sequence[str], up, scale: float, groups: Optional[Sequence[int]] = None, left: Sequence[int] = (), right: Sequence[int] = (),
                   facing: str = "frame", reference: str = "absolute", rest_positions=None,
                   foreshortening: bool = False, min_length: float = 0.0, hold_below: float = 0.1,
                   root_motion: bool = True, ground: bool = True) -> Projection:
    """Drive a drawn skeleton by 3D joint motion projected on the drawing's plane.

    Args:
        positions: ``(F, J, 3)`` BVH joint positions per frame (file units).
        char_rest: ``(K, 2)`` the character's joints in the drawing (pixels, y down).
        char_parents: ``(K,)`` parent index of each character joint (``-1``: the root; one root), parents
            listed before their children or not, either works.
        source: ``(K,)`` the BVH joint each character joint follows, ``-1`` for none (the joint then turns
            with its parent's bone, keeping its drawn offset).
        planes: ``(K,)`` per character joint, the plane of the bone ending there: 'frontal', 'sagittal' or
            'pca'. The root's entry is the plane of the root motion.
        groups: ``(K,)`` limb group of each joint (default: one group); 'pca' is resolved per group, over
            the BVH joints its joints follow (:func:`choose_plane`).
        up: ``(3,)`` the BVH's up direction.
        scale: pixels per BVH unit for the root motion (:func:`hip_height_scale`).
        left, right: paired BVH joint indices for the heading (:func:`body_frames`).
        facing: 'frame' or 'first_frame' (:func:`body_frames`).
        reference: 'first_frame', 'rest' (needs ``rest_positions``) or 'absolute' (see the module docstring).
        rest_positions: ``(J, 3)`` the BVH's rest pose.
        foreshortening: drawn length follows the projected length ratio (at least ``min_length``).
        hold_below: projected-to-3D length ratio under which a direction is held.
        root_motion: move the root by the projected, scaled root displacement (else it stays put).
        ground: lift any frame whose lowest handle is below the first frame's lowest handle.

    Returns:
        :class:`Projection`.

    Raises:
        InputError: shapes that do not agree, no root or several, a source index out of range, an
            unknown plane or reference, non-finite positions.
    """
    P = as_tensor(positions, "positions", dtype=torch.float64)
    F_, J = check_shape(P, "positions", ("F", "J", 3)).values()
    check_finite(P, "positions")
    rest = as_tensor(char_rest, "char_rest", dtype=torch.float64)
    K = check_shape(rest, "char_rest", ("K", 2))["K"]
    par, src = [int(p) for p in char_parents], [int(s) for s in source]
    if len(par) != K or len(src) != K or len(planes) != K:
        raise InputError(f"char_parents, source, planes: expected {K} entries each (one per character joint), got "
                         f"{len(par)}, {len(src)}, {len(planes)}")
    order = index_order(par, "char_parents", one_root=True)  # parents first
    bad = [s for s in src if not -1 <= s < J]
    if bad:
        raise InputError(f"source: expected BVH joint indices in [-1, {J}), got {bad[0]}")
    unknown = [p for p in planes if p not in METHODS]
    if unknown:
        raise InputError(f"planes: expected one of {', '.join(METHODS)}, got {unknown[0]!r}")
    if reference not in REFERENCES:
        raise InputError(f"reference: expected one of {', '.join(REFERENCES)}, got {reference!r}")
    if reference == "rest" and rest_positions is None:
        raise InputError("rest_positions: required with reference 'rest', got None")
    root = order[0]
    u = as_tensor(up, "up", dtype=torch.float64)
    u = u / u.norm()
    B = body_frames(P, u, left, right, facing)  # (F, 3, 3)
    origin = P[:, src[root]] if src[root] >= 0 else P[:, 0]
    local = torch.einsum("fij,fkj->fki", B, P - origin[:, None])  # (F, J, 3) left, up, forward

    groups = [0] * K if groups is None else [int(g) for g in groups]
    if len(groups) != K:
        raise InputError(f"groups: expected {K} entries (one per character joint), got {len(groups)}")
    resolved = list(planes)
    for g in sorted({groups[k] for k in range(K) if planes[k] == "pca"}):
        members = [k for k in range(K) if groups[k] == g and planes[k] == "pca"]
        used = sorted({src[k] for k in members if src[k] >= 0})
        choice = choose_plane(local[:, used]) if used else "frontal"
        for k in members:
            resolved[k] = choice
    ref_local = None
    if reference == "rest":
        R = as_tensor(rest_positions, "rest_positions", dtype=torch.float64)
        check_shape(R, "rest_positions", (J, 3))
        Br = body_frames(R[None], u, left, right, "frame")
        ref_local = torch.einsum("fij,fkj->fki", Br, R[None] - (R[src[root]] if src[root] >= 0 else R[0]))[0]
    elif reference == "first_frame":
        ref_local = local[0]

    def anchor(k):  # the BVH joint a bone ending at k starts from: the nearest mapped ancestor's
        p = par[k]
        while p >= 0 and src[p] < 0:
            p = par[p]
        return src[p] if p >= 0 else -1

    rest_vec = torch.stack([rest[k] - rest[par[k]] if par[k] >= 0 else torch.zeros(2, dtype=torch.float64)
                            for k in range(K)])
    rest_len = rest_vec.norm(dim=-1)
    rest_ang = _angle(rest_vec)
    ang = rest_ang[None].repeat(F_, 1)  # (F, K) drawn bone angles
    ratio = torch.ones(F_, K, dtype=torch.float64)
    held = torch.zeros(F_, K, dtype=torch.bool)
    driven = [False] * K
    for k in order:
        if par[k] < 0:
            ratio[:, k] = 0
            continue
        a, b = anchor(k), src[k]
        if a < 0 or b < 0 or a == b:  # no segment: turn with the parent's bone
            p = par[k]
            if par[p] >= 0:
                ang[:, k] = rest_ang[k] + ang[:, p] - rest_ang[p]
            if a == b and b >= 0 and float(rest_len[k]) > 0:  # a drawn bone on one BVH joint: no direction
                held[:, k] = True
            continue
        seg3 = local[:, b] - local[:, a]
        d = project_points(seg3, resolved[k])
        L3 = seg3.norm(dim=-1).clamp_min(1e-300)
        r = d.norm(dim=-1) / L3
        valid = r >= hold_below
        if reference == "absolute":
            ang[:, k], held[:, k] = _held_angles(d, valid, float(rest_ang[k]))
        else:
            dref = project_points(ref_local[b] - ref_local[a], resolved[k])
            rref = float(dref.norm() / (ref_local[b] - ref_local[a]).norm().clamp_min(1e-300))
            if rref >= hold_below:
                cur, held[:, k] = _held_angles(d, valid, float(_angle(dref)))
                ang[:, k] = rest_ang[k] + cur - _angle(dref)
            else:  # the reference points at the viewer: the absolute direction
                ang[:, k], held[:, k] = _held_angles(d, valid, float(rest_ang[k]))
        driven[k] = True
        if foreshortening:
            ratio[:, k] = r.clamp(min=min_length, max=1.0)
    root_pos = rest[root].expand(F_, 2).clone()
    if root_motion:
        delta = torch.zeros(F_, 3, dtype=torch.float64)
        delta[1:] = origin[1:] - origin[:-1]
        planar = project_points(torch.einsum("fij,fj->fi", B, delta), resolved[root])  # per-frame axes
        root_pos = root_pos + scale * planar.cumsum(0)
    H = torch.zeros(F_, K, 2, dtype=torch.float64)
    for k in order:
        if par[k] < 0:
            H[:, k] = root_pos
        else:
            L = rest_len[k] * ratio[:, k]
            H[:, k] = H[:, par[k]] + L[:, None] * torch.stack([torch.cos(ang[:, k]), torch.sin(ang[:, k])], -1)
    skel = torch.stack([project_points(local[:, s], resolved[k]) * scale if s >= 0 else
                        torch.full((F_, 2), float("nan"), dtype=torch.float64) for k, s in enumerate(src)], 1)
    skel = skel + root_pos[:, None]
    lift = torch.zeros(F_, dtype=torch.float64)
    if ground:
        low = H[..., 1].amax(1)
        lift = (low - low[0]).clamp_min(0)
        H[..., 1] -= lift[:, None]
    return Projection(H, resolved, ratio, held, lift, skel, local)
