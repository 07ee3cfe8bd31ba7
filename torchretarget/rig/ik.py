"""Two-bone IK of a :class:`~torchretarget.rig.rig.Rig`: the chain's rest pole, and the analytic solve.

An IK controller (``IKSpec``: root, middle and end joint, an effector and an optional pole) is
compiled into an :class:`_IK` by :mod:`torchretarget.rig.compiler`; the rig's forward pass calls
:func:`solve_ik` after forward kinematics, once per chain. Apart because both the rest-pole rule and
the solve are geometry of the chain alone: they read the bind pose and the posed world transforms,
never the rest of the rig.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence, Tuple

import numpy as np
import torch

from .rotations import rotation_between


@dataclass
class _IK:
    name: str
    nodes: Tuple[int, int, int]  # node positions of root, middle, end
    parent: int  # node position of the root's parent, -1 if none
    effector: torch.Tensor  # (3,) param indices (P = padding zero)
    pole_idx: torch.Tensor  # (3,) param indices
    rest_end: torch.Tensor  # (3,) world
    rest_pole: torch.Tensor  # (3,) world


def build_ik(name: str, nodes: Tuple[int, int, int], parent: int, effector: Sequence[int], pole_idx: Sequence[int],
             world_bind: Sequence[np.ndarray]) -> _IK:
    """The chain ``nodes`` (root, middle, end positions) with its rest end and rest pole from the bind
    world transforms ``world_bind`` (three ``(4, 4)``, one per node of the chain)."""
    pa, pb, pc = (m[:3, 3] for m in world_bind)
    mid = pa + np.dot(pb - pa, pc - pa) / max(np.dot(pc - pa, pc - pa), 1e-12) * (pc - pa)
    bend = pb - mid
    if np.linalg.norm(bend) < 1e-6 * np.linalg.norm(pc - pa):  # straight chain: bend along the
        # middle joint's local z axis, a common convention for knees and elbows
        bend = world_bind[1][:3, 2]
        bend = bend - np.dot(bend, pc - pa) / np.dot(pc - pa, pc - pa) * (pc - pa)
    rest_pole = pb + bend / np.linalg.norm(bend) * np.linalg.norm(pb - pa)
    return _IK(name, tuple(nodes), parent, torch.as_tensor(effector), torch.as_tensor(pole_idx), torch.tensor(pc),
               torch.tensor(rest_pole))


def solve_ik(ik: _IK, rot, lin, wt, pad, rest_scale: torch.Tensor) -> torch.Tensor:
    """Local rotations ``rot (B, N, 3, 3)`` with the chain of ``ik`` (root, middle joint) turned so that its end
    reaches the effector target in the plane of the pole; ``lin``, ``wt``: world linear parts and
    positions from forward kinematics, ``pad``: the padded parameters, ``rest_scale (N, 3)``."""
    a, b, c = ik.nodes
    pa, pb, pc = wt[:, a], wt[:, b], wt[:, c]
    target = ik.rest_end + pad[:, ik.effector]
    pole = ik.rest_pole + pad[:, ik.pole_idx]
    l1 = (pb - pa).norm(dim=-1, keepdim=True)
    l2 = (pc - pb).norm(dim=-1, keepdim=True)
    dv = target - pa
    dist = dv.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    u = dv / dist
    # keep the chain slightly bent: a straight chain has no defined bend plane
    d = torch.minimum(torch.maximum(dist, (l1 - l2).abs() * 1.0001 + 1e-6), (l1 + l2) * 0.9999)
    w = pole - pa
    v = w - (w * u).sum(-1, keepdim=True) * u
    v = v / v.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    cos_a = ((l1 * l1 + d * d - l2 * l2) / (2 * l1 * d)).clamp(-1.0, 1.0)
    sin_a = torch.sqrt((1 - cos_a * cos_a).clamp_min(1e-12))
    nb = pa + l1 * (cos_a * u + sin_a * v)
    nc = pa + d * u
    r1 = rotation_between(pb - pa, nb - pa)
    r2 = rotation_between((r1 @ (pc - pb)[..., None])[..., 0], nc - nb)
    s = rest_scale
    la = lin[:, a]
    par = lin[:, ik.parent] if ik.parent >= 0 else torch.eye(3, dtype=lin.dtype, device=lin.device).expand_as(la)
    new_a = r1 @ la
    loc_a = torch.linalg.solve(par, new_a) / s[a][None, None, :]
    new_b = r2 @ r1 @ lin[:, b]
    loc_b = torch.linalg.solve(new_a, new_b) / s[b][None, None, :]
    idx = torch.as_tensor([a, b], device=rot.device)
    return rot.index_copy(1, idx, torch.stack([loc_a, loc_b], 1))
