"""The BVH clip as a drawing task reads it: a frame range resampled to the animation's rate, and the
left/right joint pairs that give the performer's heading."""
from __future__ import annotations

from typing import List, Optional

import numpy as np

from ..core.errors import InputError
from .mapping import parse_joint_name


def heading_pairs(names: List[str], source: List[int], bvh_names: List[str]) -> tuple:
    """BVH ``(left, right)`` joint indices for the heading: the BVH joints of the character's left/right
    joint pairs, each pair ordered by the BVH names' sides (a quadruped's front legs may take the other
    side's BVH legs), each BVH pair once.

    Two character joints pair when :func:`~torchretarget.mocap.mapping.parse_joint_name` reads them as the
    same name (key and variant) on the two sides: ``left_hip``/``right_hip``, ``l_hip``/``r_hip``,
    ``hip.L``/``hip.R``, ``LeftHip``/``RightHip``, ``LHipJoint``/``RHipJoint``, ``lhand``/``rhand``."""
    read = [parse_joint_name(n) for n in names]
    right = {}
    for k, r in enumerate(read):
        if r.side == "R":
            right.setdefault((r.key, r.variant), k)
    pairs = set()
    for k, r in enumerate(read):
        o = right.get((r.key, r.variant)) if r.side == "L" else None
        if o is None or source[k] < 0 or source[o] < 0 or source[k] == source[o]:
            continue
        a, b = source[k], source[o]
        sa, sb = parse_joint_name(bvh_names[a]).side, parse_joint_name(bvh_names[b]).side
        if (sa, sb) == ("R", "L"):
            a, b = b, a
        pairs.add((a, b))
    pairs = sorted(pairs)
    return [a for a, _ in pairs], [b for _, b in pairs]


def resample(bvh, start: int, stop: Optional[int], fps: Optional[float]) -> tuple:
    """``(F, J, 3)`` world positions of frames ``start..stop`` of ``bvh``, resampled to ``fps`` (linear
    interpolation between the clip's frames; None keeps them), and the output frame rate."""
    n = bvh.num_frames
    stop = n if stop is None else stop
    if start >= n or stop > n:
        key, value = ("motion.start", start) if start >= n else ("motion.stop", stop)
        raise InputError(f"{key}: expected a frame of {bvh.path} (0..{n - 1}, {n} frames), got {value}")
    P = bvh.world_positions(slice(start, stop))
    if fps is None or abs(fps - bvh.fps) < 1e-9 * bvh.fps:
        return P, float(bvh.fps)
    t = np.arange(0.0, (P.shape[0] - 1) / bvh.fps + 1e-9, 1.0 / fps) * bvh.fps  # in source frames
    i0 = np.minimum(np.floor(t).astype(np.int64), P.shape[0] - 1)
    i1 = np.minimum(i0 + 1, P.shape[0] - 1)
    w = (t - i0)[:, None, None]
    return P[i0] * (1 - w) + P[i1] * w, float(fps)
