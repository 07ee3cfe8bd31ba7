"""Sampling glTF animations: frame times, channel interpolation (step, linear, slerp, cubic), poses."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Union

import numpy as np

from ...core.errors import InputError

from .read import GltfChannel, GltfModel

def animation_times(model: GltfModel, animation: Union[None, int, str] = None, fps: float = 30.0) -> np.ndarray:
    """Frame times ``(F,)`` in seconds: from the animation's first key to its last, at ``fps``."""
    if not (isinstance(fps, (int, float)) and np.isfinite(fps) and fps > 0):
        raise InputError(f"fps: expected a positive number, got {fps!r}")
    anim = model.animations[model.animation_index(animation)]
    count = int(np.floor((anim.end - anim.start) * fps + 1e-6)) + 1
    return anim.start + np.arange(count) / fps


def _slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    dot = np.sum(q0 * q1, -1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)  # shortest path
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin = np.sin(theta)
    small = sin < 1e-6
    w0 = np.where(small, 1 - u, np.sin((1 - u) * theta) / np.where(small, 1, sin))
    w1 = np.where(small, u, np.sin(u * theta) / np.where(small, 1, sin))
    q = w0 * q0 + w1 * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def sample_channel(ch: GltfChannel, times: np.ndarray) -> np.ndarray:
    """Values ``(F, C)`` of a channel at ``times`` (clamped to its key range), per the glTF rules:
    STEP holds, LINEAR lerps (slerp for rotations), CUBICSPLINE is a Hermite spline with tangents
    scaled by the key interval; rotations are normalised."""
    t = np.clip(np.asarray(times, dtype=np.float64), ch.times[0], ch.times[-1])
    k = len(ch.times)
    cubic = ch.interpolation == "CUBICSPLINE"
    vals = ch.values[:, 1] if cubic else ch.values
    if k == 1:
        out = np.repeat(vals[:1], len(t), 0)
    else:
        i = np.clip(np.searchsorted(ch.times, t, side="right") - 1, 0, k - 2)
        t0, t1 = ch.times[i], ch.times[i + 1]
        dt = t1 - t0
        u = np.where(dt > 0, (t - t0) / np.where(dt > 0, dt, 1), 0.0)[:, None]
        if ch.interpolation == "STEP":
            out = np.where(u >= 1.0, vals[i + 1], vals[i])
        elif cubic:
            p0, p1 = vals[i], vals[i + 1]
            m0 = ch.values[i, 2] * dt[:, None]
            m1 = ch.values[i + 1, 0] * dt[:, None]
            u2, u3 = u * u, u * u * u
            out = (2 * u3 - 3 * u2 + 1) * p0 + (u3 - 2 * u2 + u) * m0 + (-2 * u3 + 3 * u2) * p1 + (u3 - u2) * m1
        elif ch.path == "rotation":
            out = _slerp(vals[i], vals[i + 1], u)
        else:
            out = (1 - u) * vals[i] + u * vals[i + 1]
    if ch.path == "rotation":
        out = out / np.maximum(np.linalg.norm(out, axis=-1, keepdims=True), 1e-12)
    return out


@dataclass
class AnimationPose:
    """Local node transforms over time: ``translation (F, N, 3)``, ``rotation (F, N, 4)`` (x, y, z, w),
    ``scale (F, N, 3)``, and morph ``weights`` per mesh node index ``(F, M)``."""

    times: np.ndarray
    translation: np.ndarray
    rotation: np.ndarray
    scale: np.ndarray
    weights: Dict[int, np.ndarray]
    animated: Dict[str, set]  # path -> nodes it animates


def sample_pose(model: GltfModel, animation: Union[None, int, str] = None, times=None, fps: float = 30.0
                ) -> AnimationPose:
    """Evaluate an animation at ``times`` (default: :func:`animation_times` at ``fps``).

    Nodes the animation does not touch keep their rest transforms; morph weights default to the
    node's (or mesh's) default weights.
    """
    idx = model.animation_index(animation)
    anim = model.animations[idx]
    times = animation_times(model, idx, fps) if times is None else np.asarray(times, dtype=np.float64).reshape(-1)
    f = len(times)
    tr = np.repeat(model.rest_translation[None], f, 0)
    rot = np.repeat(model.rest_rotation[None], f, 0)
    sc = np.repeat(model.rest_scale[None], f, 0)
    weights = {mn.node: np.repeat(mn.default_weights[None], f, 0) for mn in model.mesh_nodes}
    animated: Dict[str, set] = {"translation": set(), "rotation": set(), "scale": set(), "weights": set()}
    for ch in anim.channels:
        v = sample_channel(ch, times)
        animated[ch.path].add(ch.node)
        if ch.path == "translation":
            tr[:, ch.node] = v
        elif ch.path == "rotation":
            rot[:, ch.node] = v
        elif ch.path == "scale":
            sc[:, ch.node] = v
        elif ch.node in weights and v.shape[1] == weights[ch.node].shape[1]:
            weights[ch.node] = v
    return AnimationPose(times, tr, rot, sc, weights, animated)
