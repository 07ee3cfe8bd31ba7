"""Unwrap recovered rotation curves: the same rotations, without whole turns an animator cannot key.

A rig's FK rotation is a rotation vector ``v`` (``J.rx/ry/rz``, radians, bounds +-4 pi), and ``v`` and
``v + 2 pi k v/|v|`` are one rotation for every integer ``k``. A solver started from the previous
frame can cross ``|v| = pi`` and walk on towards ``2 pi`` (where the vector's direction turns fast for
a small change of rotation), or land on another equivalent: the curve then spans whole turns
(RobotExpressive's Dance onto Casual Female: ``Torso.rx`` over 12 rad) that are no motion at all,
and a loop seems open by ``2 pi``. :func:`unwrap_rotations` picks, per joint, frame 0's equivalent
closest to a reference (the source's frame 0 for the joints both rigs name alike, else the first
frame's values) and then each frame's equivalent closest to the previous frame's, so that spans and
loop closure measure real motion. The meshes do not change (the rotations are the same).
"""
from __future__ import annotations

import math
from typing import Optional

import torch


def _equivalents(v: torch.Tensor, turns: int, to: torch.Tensor) -> torch.Tensor:
    """``(2 turns + 1, ..., 3)``: ``v + 2 pi k v/|v|`` for ``k = -turns..turns`` (``k = 0`` first). The
    identity (``v = 0``) has no axis: its whole turns are taken about ``to``'s (a spin passing 2 pi)."""
    n = v.norm(dim=-1, keepdim=True)
    nt = to.norm(dim=-1, keepdim=True)
    unit = torch.where(n > 1e-6, v / n.clamp_min(1e-12),
                       torch.where(nt > 1e-6, to / nt.clamp_min(1e-12), torch.zeros_like(v)))
    ks = [0] + [s * k for k in range(1, turns + 1) for s in (-1, 1)]
    return torch.stack([unit * (n + 2.0 * math.pi * k) if k else v for k in ks])


def _closest(v: torch.Tensor, to: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor, turns: int) -> torch.Tensor:
    """Per row of ``v (J, 3)``: its equivalent within ``[lower, upper]`` closest to ``to (J, 3)`` (``v``
    itself where no other equivalent is in bounds and closer)."""
    cand = _equivalents(v, turns, to)                                     # (K, J, 3)
    ok = ((cand >= lower - 1e-9) & (cand <= upper + 1e-9)).all(-1)     # (K, J)
    d = (cand - to).norm(dim=-1)
    d = torch.where(ok, d, torch.full_like(d, math.inf))
    d[0] = torch.where(ok[0], d[0], torch.zeros_like(d[0]))           # out of bounds already: keep as is
    best = d.argmin(0)
    return cand[best, torch.arange(v.shape[0], device=best.device)]


def rotation_triples(rig) -> torch.Tensor:
    """``(R, 3)`` parameter indices of each FK rotation vector of ``rig`` (``-1`` for an axis the
    rig does not solve, which stays 0); empty for a rig without FK rotations."""
    idx = getattr(rig, "_fk_idx", None)
    if idx is None or idx.numel() == 0:
        return torch.zeros(0, 3, dtype=torch.long, device=rig.device)
    idx = idx.clone()
    idx[idx >= rig.n_params] = -1
    return idx


def unwrap_rotations(rig, params: torch.Tensor, reference: Optional[torch.Tensor] = None, *,
                     turns: int = 2) -> torch.Tensor:
    """``params (F, P)`` with every FK rotation vector made continuous over the frames.

    Args:
        rig: the :class:`~torchretarget.rig.Rig` whose parameters ``params`` are.
        params: ``(F, P)`` per-frame parameters.
        reference: ``(P,)`` values frame 0's rotations should start near (e.g. the source's frame 0
            mapped by name, else the first frame's values); None: the rest (zero rotation), i.e.
            frame 0 takes its shortest equivalent.
        turns: the most whole turns removed per frame step.

    Returns:
        ``(F, P)``: the same rotations (and every other parameter as given).
    """
    out = params.clone()
    triples = rotation_triples(rig)
    if triples.shape[0] == 0 or params.shape[0] == 0:
        return out
    pad = torch.cat([out, torch.zeros_like(out[:, :1])], 1)           # index -1: the zero column
    lo = torch.cat([rig.lower.to(out.dtype), out.new_zeros(1)])[triples]
    hi = torch.cat([rig.upper.to(out.dtype), out.new_zeros(1)])[triples]
    v = pad[:, triples]                                                  # (F, R, 3)
    ref = torch.zeros_like(v[0]) if reference is None else \
        torch.cat([reference.to(out.dtype), out.new_zeros(1)])[triples]
    prev = _closest(v[0], ref, lo, hi, turns)
    rows = [prev]
    for f in range(1, v.shape[0]):
        prev = _closest(v[f], prev, lo, hi, turns)
        rows.append(prev)
    w = torch.stack(rows)
    for a in range(3):
        keep = triples[:, a] >= 0
        out[:, triples[keep, a]] = w[:, keep, a]
    return out
