"""Rotations: axis-angle (exponential map), quaternions, rotations between vectors, in torch; and their
numpy twins for files (glTF's quaternions and TRS matrices, :func:`quat_to_matrix`, :func:`matrix_to_quat`,
:func:`trs_matrix`), kept here so that both are tested equal (tests/core/test_rotations.py).

The rig's rotation parameters are rotation vectors (axis times angle, radians) relative to a
joint's rest rotation: zero is the rest pose, the map is smooth everywhere (the first-order
expansion is used near zero), and its gradient is well scaled for LBFGS around the rest pose.

Convention: rotations are ``(..., 3, 3)`` matrices acting on column vectors; quaternions are
``(..., 4)`` in glTF order ``(x, y, z, w)``.
"""
from __future__ import annotations

import math

import numpy as np
import torch


def skew(v: torch.Tensor) -> torch.Tensor:
    """``(..., 3)`` -> ``(..., 3, 3)`` cross-product matrices ``[v]x``."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([torch.stack([o, -z, y], -1), torch.stack([z, o, -x], -1), torch.stack([-y, x, o], -1)], -2)


def axis_angle_to_matrix(v: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula, ``(..., 3)`` rotation vectors (radians) to ``(..., 3, 3)`` rotations.

    Smooth at zero: ``sin(t)/t`` and ``(1 - cos t)/t^2`` switch to their Taylor series below 1e-4
    so the gradient stays finite at the rest pose.
    """
    t2 = (v * v).sum(-1, keepdim=True)
    small = t2 < 1e-8
    t2s = torch.where(small, torch.ones_like(t2), t2)
    t = torch.sqrt(t2s)
    a = torch.where(small, 1.0 - t2 / 6.0, torch.sin(t) / t)
    b = torch.where(small, 0.5 - t2 / 24.0, (1.0 - torch.cos(t)) / t2s)
    k = skew(v)
    eye = torch.eye(3, dtype=v.dtype, device=v.device).expand(k.shape)
    return eye + a[..., None] * k + b[..., None] * (k @ k)


def matrix_to_axis_angle(r: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3)`` rotations to rotation vectors ``(..., 3)`` with angle in ``[0, pi]`` (via quaternions)."""
    q = matrix_to_quaternion(r)
    xyz, w = q[..., :3], q[..., 3:]
    n = xyz.norm(dim=-1, keepdim=True)
    angle = 2.0 * torch.atan2(n, w)
    scale = torch.where(n > 1e-8, angle / n.clamp_min(1e-12), 2.0 / w.clamp_min(1e-12))
    return xyz * scale


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """``(..., 4)`` quaternions ``(x, y, z, w)`` (normalised here) to ``(..., 3, 3)``."""
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    x, y, z, w = q.unbind(-1)
    return torch.stack([
        torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        torch.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        torch.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], -2)


def matrix_to_quaternion(r: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3)`` rotations to unit quaternions ``(..., 4)`` ``(x, y, z, w)`` with ``w >= 0``.

    Uses the numerically best of the four Shepperd branches per matrix.
    """
    m = r.reshape(-1, 3, 3)
    m00, m11, m22 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    d21, d02, d10 = m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]
    s01, s02, s12 = m[:, 0, 1] + m[:, 1, 0], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1]
    cands = torch.stack([
        torch.stack([d21, d02, d10, 1 + m00 + m11 + m22], -1),
        torch.stack([1 + m00 - m11 - m22, s01, s02, d21], -1),
        torch.stack([s01, 1 - m00 + m11 - m22, s12, d02], -1),
        torch.stack([s02, s12, 1 - m00 - m11 + m22, d10], -1),
    ], 1)  # (n, 4 branches, 4): each is 4*q*q_k for the branch's largest component k
    diag = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    best = diag.argmax(-1)
    q = cands[torch.arange(m.shape[0], device=m.device), best]
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    q = torch.where(q[:, 3:] < 0, -q, q)
    return q.reshape(*r.shape[:-2], 4)


def rotation_between(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """The smallest rotation ``(..., 3, 3)`` taking direction ``a (..., 3)`` to direction ``b (..., 3)``.

    Undefined for opposite directions (the formula divides by ``1 + cos``); callers keep away from it.
    """
    a = a / a.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    b = b / b.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    k = skew(torch.cross(a, b, dim=-1))
    c = (a * b).sum(-1)[..., None, None]
    eye = torch.eye(3, dtype=a.dtype, device=a.device).expand(k.shape)
    return eye + k + (k @ k) / (1.0 + c).clamp_min(1e-6)


def unwrap_axis_angle(v: torch.Tensor) -> torch.Tensor:
    """Make a sequence ``(F, ..., 3)`` of rotation vectors continuous in time.

    ``v`` and ``v - 2*pi*v/|v|`` are the same rotation; each frame takes the equivalent closest to
    the previous frame's, so curves do not jump where an angle crosses pi.
    """
    out = [v[0]]
    for f in range(1, v.shape[0]):
        cur = v[f]
        n = cur.norm(dim=-1, keepdim=True)
        unit = torch.where(n > 1e-8, cur / n.clamp_min(1e-12), torch.zeros_like(cur))
        best = cur
        best_d = (cur - out[-1]).norm(dim=-1, keepdim=True)
        for k in (-1.0, 1.0):
            cand = unit * (n + 2.0 * math.pi * k)
            d = (cand - out[-1]).norm(dim=-1, keepdim=True)
            take = d < best_d - 1e-9
            best = torch.where(take, cand, best)
            best_d = torch.where(take, d, best_d)
        out.append(best)
    return torch.stack(out)


# ----------------------------------------------------------------------------------------------
# numpy twins (glTF files)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """``(..., 4)`` quaternions ``(x, y, z, w)`` (normalised here) to ``(..., 3, 3)`` rotations."""
    q = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], -2)


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` rotations to unit quaternions ``(..., 4)`` ``(x, y, z, w)`` with ``w >= 0``."""
    m = np.asarray(m, dtype=np.float64)
    shape = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    tr = np.trace(m, axis1=1, axis2=2)
    cand = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], -1)
    best = cand.argmax(-1)
    q = np.zeros((m.shape[0], 4))
    for k in range(4):
        sel = best == k
        if not sel.any():
            continue
        r = m[sel]
        if k == 0:
            s = np.sqrt(np.maximum(1.0 + tr[sel], 1e-12)) * 2
            q[sel] = np.stack([(r[:, 2, 1] - r[:, 1, 2]) / s, (r[:, 0, 2] - r[:, 2, 0]) / s,
                               (r[:, 1, 0] - r[:, 0, 1]) / s, 0.25 * s], -1)
        else:
            i, j, l = [(0, 1, 2), (1, 2, 0), (2, 0, 1)][k - 1]
            s = np.sqrt(np.maximum(1.0 + r[:, i, i] - r[:, j, j] - r[:, l, l], 1e-12)) * 2
            v = np.zeros((r.shape[0], 4))
            v[:, i] = 0.25 * s
            v[:, j] = (r[:, j, i] + r[:, i, j]) / s
            v[:, l] = (r[:, l, i] + r[:, i, l]) / s
            v[:, 3] = (r[:, l, j] - r[:, j, l]) / s
            q[sel] = v
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    q[q[:, 3] < 0] *= -1
    return q.reshape(*shape, 4)


def trs_matrix(t: np.ndarray, q: np.ndarray, s: np.ndarray) -> np.ndarray:
    """``(..., 4, 4)`` matrices ``T @ R @ S`` from translations, quaternions (x, y, z, w) and scales."""
    m = np.zeros(t.shape[:-1] + (4, 4))
    m[..., :3, :3] = quat_to_matrix(q) * s[..., None, :]
    m[..., :3, 3] = t
    m[..., 3, 3] = 1.0
    return m
