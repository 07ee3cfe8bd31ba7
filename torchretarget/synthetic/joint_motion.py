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
from ..core.skeleton import skeleton_order as core_skeleton_order

__all__ = ["MOTION_PRESETS", "skeleton_order", "swing_skeleton"]

# (peak angle in radians of a limb joint's swing, the root's travel as a fraction of the skeleton's height,
# outward): "outward" swings turn each limb only away from the rest of the body, so limbs do not cross
# the body or each other; otherwise limbs swing both ways and may cross (the hard case).
MOTION_PRESETS: Dict[str, Tuple[float, float, bool]] = {
    "moderate": (0.30, 0.03, True),  # the capture harness's calibrated case (docs/matching.md)
    "large": (0.70, 0.06, False),  # the hard case: limbs swing both ways and cross the body
    "crossing": (0.30, 0.03, False),  # "moderate" before the calibration, the same paths
}


def skeleton_order(parents: Mapping[str, Optional[str]]) -> List[str]:
    """Joint names ordered so that every parent comes before its children.

    Raises:
        InputError: a parent that is not a joint, no root, or a cycle.
    """
    return core_skeleton_order(parents, "parents")


def swing_skeleton(joints: Mapping[str, Sequence[float]], parents: Mapping[str, Optional[str]],
                   n_frames: int = 48, motion: str = "moderate", seed: int = 0,
                   amplitude: Optional[float] = None) -> torch.Tensor:
    """Closed-loop joint paths ``(F, K, 2)`` (float64, in the order of ``joints``) for a 2D skeleton.

    Every joint with children rotates its subtree about itself; trunk joints (those whose subtree holds
    more than a third of the skeleton) by ``a/3 * (sin(2 pi c t / F + phi) - sin phi)`` (c = 1 or 2
    cycles over the clip, random phase phi, so frame 0 is the rest pose). Limb joints: in the "outward"
    presets by ``+-a * (1 - cos(2 pi c t / F)) / 2``, the sign that leaves the subtree's bones farther
    from the other bones at the peak (a limb opens and closes back rather than folding into the body or a
    neighbour); otherwise by ``a * (sin(2 pi c t / F + phi) - sin phi)``, either way, up to 2a from rest,
    crossing the body where it lies that way. The root travels along a small closed loop. Bone lengths
    are exactly preserved.

    Args:
        joints: name -> (x, y) rest positions, pixels.
        parents: name -> parent name (None for the root); the same names as ``joints``.
        n_frames: F >= 2.
        motion: ``"moderate"``, ``"large"`` or ``"crossing"`` (see ``MOTION_PRESETS``).
        seed: seed of the phases and cycle counts.
        amplitude: overrides the preset's limb amplitude, radians.
    """
    if motion not in MOTION_PRESETS:
        raise InputError(f"motion: expected one of {', '.join(MOTION_PRESETS)}, got {motion!r}")
    if n_frames < 2:
        raise InputError(f"n_frames: expected >= 2, got {n_frames}")
    if set(joints) != set(parents):
        raise InputError(f"joints and parents name different joints: {sorted(set(joints) ^ set(parents))}")
    limb_amp, travel, outward = MOTION_PRESETS[motion]
    if amplitude is not None:
        limb_amp = float(amplitude)
    names = list(joints)
    order = skeleton_order(parents)
    rest = {n: np.asarray(joints[n], dtype=np.float64) for n in names}
    children: Dict[str, List[str]] = {n: [] for n in names}
    for n in names:
        if parents[n] is not None:
            children[parents[n]].append(n)

    def subtree(n: str) -> List[str]:
        return [n] + [m for c in children[n] for m in subtree(c)]

    def bone_samples(bones: List[Tuple[str, str]], pos: Mapping[str, np.ndarray]) -> np.ndarray:
        """Points along the bones (parent, child), the ends near the parent left out."""
        u = np.linspace(0.3, 1.0, 8)[:, None]
        pts = [pos[a][None] + u * (pos[b] - pos[a])[None] for a, b in bones]
        return np.concatenate(pts) if pts else np.zeros((0, 2))

    def opening_sign(n: str, angle: float) -> float:
        """+1 or -1: the turn of the subtree below ``n`` that leaves it farther from the other bones."""
        below = subtree(n)[1:]
        mine = [(parents[m], m) for m in below]
        other = [(parents[m], m) for m in names if parents[m] is not None and m not in below and m != n]
        if parents[n] is not None:
            other.append((n, parents[n]))  # its own bone, the end at the pivot left out
        theirs = bone_samples(other, rest)
        if not len(theirs):
            return 1.0
        best, sign = -1.0, 1.0
        for sg in (1.0, -1.0):
            c, s_ = math.cos(sg * angle), math.sin(sg * angle)
            turned = {m: rest[n] + np.array([[c, -s_], [s_, c]]) @ (rest[m] - rest[n]) for m in below}
            turned[n] = rest[n]
            pts = bone_samples(mine, turned)
            clear = float(np.linalg.norm(pts[:, None] - theirs[None], axis=-1).min(1).mean())
            if clear > best + 1e-9:
                best, sign = clear, sg
        return sign

    rng = np.random.default_rng(seed)
    t = np.arange(n_frames, dtype=np.float64) / n_frames
    angle: Dict[str, np.ndarray] = {}
    for n in order:  # the same draw order for the same skeleton: reproducible per seed
        phase = rng.uniform(0.0, 2.0 * math.pi)
        cycles = int(rng.integers(1, 3))
        if not children[n]:
            angle[n] = np.zeros(n_frames)
            continue
        if len(subtree(n)) > len(names) / 3:  # trunk
            angle[n] = limb_amp / 3.0 * (np.sin(2.0 * math.pi * cycles * t + phase) - math.sin(phase))
        elif outward:
            angle[n] = opening_sign(n, limb_amp) * limb_amp * 0.5 * (1.0 - np.cos(2.0 * math.pi * cycles * t))
        else:
            angle[n] = limb_amp * (np.sin(2.0 * math.pi * cycles * t + phase) - math.sin(phase))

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
