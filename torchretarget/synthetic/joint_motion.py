"""Known joint motion for any 2D skeleton: closed-loop swings about the parent joints.

The evaluation harness (``scripts/eval_capture.py``) and the ARAP measurements drive a drawn character
(an AnimatedDrawings folder: joints and their parents) along these paths, so every frame's true key-point
positions are known. Frame 0 is the rest pose (the drawing as it is), and the motion is periodic over the
clip: frame ``n_frames`` would equal frame 0, so a tracker that drifts shows it on the last frames.

Convention: pixels, x right, y down; a positive angle turns +x towards +y (clockwise on screen).
"""
from __future__ import annotations

import math
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np
import torch

from ..core.errors import InputError

__all__ = ["MOTION_PRESETS", "skeleton_order", "swing_skeleton"]

# amplitude (radians) of a limb joint's swing and the root's travel (fraction of the skeleton's height)
MOTION_PRESETS: Dict[str, Tuple[float, float]] = {"moderate": (0.30, 0.03), "large": (0.70, 0.06)}


def skeleton_order(parents: Mapping[str, Optional[str]]) -> List[str]:
    """Joint names ordered so that every parent comes before its children.

    Raises:
        InputError: a parent that is not a joint, no root, or a cycle.
    """
    names = list(parents)
    for name, parent in parents.items():
        if parent is not None and parent not in parents:
            raise InputError(f"joint {name!r}: parent {parent!r} is not a joint (joints: {', '.join(names)})")
    order: List[str] = []
    placed = set()
    while len(order) < len(names):
        ready = [n for n in names if n not in placed and (parents[n] is None or parents[n] in placed)]
        if not ready:
            left = [n for n in names if n not in placed]
            raise InputError(f"the skeleton has a cycle or no root among joints {', '.join(left)}")
        order.extend(ready)
        placed.update(ready)
    return order


def swing_skeleton(joints: Mapping[str, Sequence[float]], parents: Mapping[str, Optional[str]],
                   n_frames: int = 48, motion: str = "moderate", seed: int = 0,
                   amplitude: Optional[float] = None) -> torch.Tensor:
    """Closed-loop joint paths ``(F, K, 2)`` (float64, in the order of ``joints``) for a 2D skeleton.

    Every joint with children rotates its subtree about itself by ``a * (sin(2 pi c t / F + phi) - sin phi)``
    (c = 1 or 2 cycles over the clip, random phase phi, so frame 0 is the rest pose); trunk joints
    (those whose subtree holds most of the skeleton) swing at a third of the limbs' amplitude. The root
    travels along a small closed loop. Bone lengths are exactly preserved.

    Args:
        joints: name -> (x, y) rest positions, pixels.
        parents: name -> parent name (None for the root); the same names as ``joints``.
        n_frames: F >= 2.
        motion: ``"moderate"`` or ``"large"`` (see ``MOTION_PRESETS``).
        seed: seed of the phases and cycle counts.
        amplitude: overrides the preset's limb amplitude, radians.
    """
    if motion not in MOTION_PRESETS:
        raise InputError(f"motion: expected one of {', '.join(MOTION_PRESETS)}, got {motion!r}")
    if n_frames < 2:
        raise InputError(f"n_frames: expected >= 2, got {n_frames}")
    if set(joints) != set(parents):
        raise InputError(f"joints and parents name different joints: {sorted(set(joints) ^ set(parents))}")
    limb_amp, travel = MOTION_PRESETS[motion]
    if amplitude is not None:
        limb_amp = float(amplitude)
    names = list(joints)
    order = skeleton_order(parents)
    rest = {n: np.asarray(joints[n], dtype=np.float64) for n in names}
    children: Dict[str, List[str]] = {n: [] for n in names}
    for n in names:
        if parents[n] is not None:
            children[parents[n]].append(n)

    def subtree_size(n: str) -> int:
        return 1 + sum(subtree_size(c) for c in children[n])

    rng = np.random.default_rng(seed)
    t = np.arange(n_frames, dtype=np.float64) / n_frames
    angle: Dict[str, np.ndarray] = {}
    for n in order:  # the same draw order for the same skeleton: reproducible per seed
        phase = rng.uniform(0.0, 2.0 * math.pi)
        cycles = int(rng.integers(1, 3))
        if not children[n]:
            angle[n] = np.zeros(n_frames)
            continue
        amp = limb_amp / 3.0 if subtree_size(n) > len(names) / 3 else limb_amp
        angle[n] = amp * (np.sin(2.0 * math.pi * cycles * t + phase) - math.sin(phase))

    pts = np.stack([rest[n] for n in names])
    height = float(np.ptp(pts[:, 1])) or 1.0
    root_phase = rng.uniform(0.0, 2.0 * math.pi, size=2)
    offset = travel * height * np.stack([np.sin(2.0 * math.pi * t + root_phase[0]) - math.sin(root_phase[0]),
                                         0.5 * (np.sin(4.0 * math.pi * t + root_phase[1]) - math.sin(root_phase[1]))],
                                        axis=1)
    out: Dict[str, np.ndarray] = {}
    total: Dict[str, np.ndarray] = {}  # accumulated rotation applied to a joint's child bones
    for n in order:
        p = parents[n]
        if p is None:
            out[n] = rest[n][None, :] + offset
            total[n] = angle[n]
            continue
        bone = rest[n] - rest[p]
        c, s = np.cos(total[p]), np.sin(total[p])
        out[n] = out[p] + np.stack([c * bone[0] - s * bone[1], s * bone[0] + c * bone[1]], axis=1)
        total[n] = total[p] + angle[n]
    return torch.from_numpy(np.stack([out[n] for n in names], axis=1))
