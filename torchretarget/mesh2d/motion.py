"""Motion mapping: the source key-points' motion, scaled to the target, drives the target's handles."""
from __future__ import annotations

from typing import Optional

import torch

from ..core.checks import as_tensor, check_finite, check_shape
from ..core.errors import InputError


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
    src = as_tensor(source_keypoints, "source_keypoints")
    if not src.is_floating_point():
        src = src.to(torch.float64)
    F, K = check_shape(src, "source_keypoints", ("F", "K", 2)).values()
    check_finite(src, "source_keypoints")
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
