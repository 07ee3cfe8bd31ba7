"""Synthetic articulated cartoons with ground-truth joint trajectories.

A character is a skeleton of named joints and a set of parts drawn between them (capsules for limbs,
ellipses for the torso, a disc for the head). Limbs rotate about their parent joints over time, so
the silhouette deforms the way a drawn walk cycle does, and the exact joint positions of every frame
are known. The demo and the tests use it; nothing is downloaded.

Convention: pixel coordinates, x right, y down; angles in radians, 0 pointing down (+y), positive
turning from +y towards +x... i.e. a limb with angle ``a`` points along ``(sin a, cos a)``.
"""
from __future__ import annotations

import math
from typing import Dict, List, NamedTuple, Tuple

import numpy as np
import torch

from ..core.errors import InputError

JOINTS = ["pelvis", "neck", "head", "l_shoulder", "l_elbow", "l_hand", "r_shoulder", "r_elbow", "r_hand",
          "l_hip", "l_knee", "l_foot", "r_hip", "r_knee", "r_foot"]
# limb chains: (joint, parent, rest angle relative to the parent segment (outward positive), length key)
_LIMBS = [
    ("l_elbow", "l_shoulder", 0.95, "upper_arm"), ("l_hand", "l_elbow", -0.2, "lower_arm"),
    ("r_elbow", "r_shoulder", 0.95, "upper_arm"), ("r_hand", "r_elbow", -0.2, "lower_arm"),
    ("l_knee", "l_hip", 0.30, "thigh"), ("l_foot", "l_knee", -0.12, "shin"),
    ("r_knee", "r_hip", 0.30, "thigh"), ("r_foot", "r_knee", -0.12, "shin"),
]


class SyntheticClip(NamedTuple):
    """A generated clip.

    Attributes:
        images: ``(F, 4, H, W)`` RGBA in [0, 1]; the background is opaque (plain colour) unless
            ``transparent`` was asked, then alpha is the character's coverage.
        masks: ``(F, H, W)`` bool ground-truth silhouettes (coverage > 0.5).
        joints: ``(F, J, 2)`` ground-truth joint positions, pixels.
        joint_names: the J names.
        fps: frame rate the motion was designed for.
    """

    images: torch.Tensor
    masks: torch.Tensor
    joints: torch.Tensor
    joint_names: List[str]
    fps: float


class Proportions(NamedTuple):
    torso_width: float
    torso_height: float
    head_radius: float
    upper_arm: float
    lower_arm: float
    thigh: float
    shin: float
    limb_radius: float
    colors: Tuple[Tuple[float, float, float], ...]  # torso, head, arms, legs


def _proportions(seed: int, style: str) -> Proportions:
    rng = np.random.default_rng(seed)
    j = lambda lo, hi: float(rng.uniform(lo, hi))
    if style == "cartoon":
        return Proportions(j(0.20, 0.24), j(0.26, 0.30), j(0.09, 0.11), j(0.14, 0.16), j(0.13, 0.15),
                           j(0.16, 0.18), j(0.15, 0.17), j(0.035, 0.045),
                           ((0.85, 0.35, 0.25), (0.95, 0.78, 0.6), (0.85, 0.35, 0.25), (0.2, 0.3, 0.7)))
    if style == "target":  # chubbier, shorter limbs, other colours: a different visual style
        return Proportions(j(0.28, 0.31), j(0.24, 0.27), j(0.12, 0.13), j(0.12, 0.13), j(0.11, 0.12),
                           j(0.13, 0.14), j(0.12, 0.13), j(0.05, 0.055),
                           ((0.25, 0.65, 0.35), (0.98, 0.85, 0.45), (0.2, 0.5, 0.3), (0.45, 0.3, 0.2)))
    raise InputError(f"style: expected 'cartoon' or 'target', got {style!r}")


def _angles(motion: str, t: torch.Tensor, phase: float) -> Dict[str, torch.Tensor]:
    """Per-joint angle offsets (radians) over time ``t`` in cycles."""
    w = 2 * math.pi * t + phase
    zero = torch.zeros_like(t)
    if motion == "walk":
        return {"l_elbow": 0.35 * torch.sin(w), "r_elbow": 0.35 * torch.sin(w),
                "l_hand": 0.25 * torch.sin(w - 0.6), "r_hand": 0.25 * torch.sin(w + 0.6),
                # legs swing less than their rest spread, so they never touch (a closed crotch gap would
                # change the silhouette's topology, which no contour tracker follows)
                "l_knee": 0.24 * torch.sin(w + math.pi), "r_knee": 0.24 * torch.sin(w),
                "l_foot": 0.25 * torch.clamp(torch.sin(w + math.pi - 0.8), min=0),
                "r_foot": -0.25 * torch.clamp(torch.sin(w - 0.8), min=0),
                "bob": 0.02 * torch.cos(2 * w), "sway": 0.015 * torch.sin(w), "lean": 0.04 * torch.sin(w)}
    if motion == "wave":
        return {"l_elbow": zero, "l_hand": zero, "r_elbow": -0.9 + 0.2 * torch.cos(w) - 0.9,
                "r_hand": -0.6 + 0.6 * torch.sin(2 * w), "l_knee": zero, "r_knee": zero, "l_foot": zero,
                "r_foot": zero, "bob": zero, "sway": zero, "lean": 0.03 * torch.sin(w)}
    if motion == "jump":
        up = torch.clamp(torch.sin(w), min=0)
        return {"l_elbow": -0.8 * up, "r_elbow": 0.8 * up, "l_hand": -0.4 * up, "r_hand": 0.4 * up,
                "l_knee": 0.25 * (1 - up), "r_knee": -0.25 * (1 - up), "l_foot": -0.3 * (1 - up),
                "r_foot": 0.3 * (1 - up), "bob": -0.12 * up, "sway": zero, "lean": zero}
    raise InputError(f"motion: expected 'walk', 'wave' or 'jump', got {motion!r}")


def _skeleton(p: Proportions, offsets: Dict[str, torch.Tensor], size: Tuple[int, int],
              n: int) -> torch.Tensor:
    """Joint positions ``(F, J, 2)`` in pixels."""
    w, h = size
    s = float(min(w, h))
    cx = w / 2 + offsets["sway"] * s
    pelvis_y = h * 0.55 + offsets["bob"] * s
    lean = offsets["lean"]
    pos: Dict[str, torch.Tensor] = {}
    pos["pelvis"] = torch.stack([cx, pelvis_y], -1)
    up = torch.stack([torch.sin(lean), -torch.cos(lean)], -1)  # torso axis, towards the head
    side = torch.stack([torch.cos(lean), torch.sin(lean)], -1)  # towards the character's left (screen right)
    pos["neck"] = pos["pelvis"] + up * p.torso_height * s
    pos["head"] = pos["neck"] + up * (p.head_radius * 0.9 * s)
    shoulder_drop = 0.15 * p.torso_height * s
    pos["l_shoulder"] = pos["neck"] - up * shoulder_drop + side * (p.torso_width * 0.45 * s)
    pos["r_shoulder"] = pos["neck"] - up * shoulder_drop - side * (p.torso_width * 0.45 * s)
    pos["l_hip"] = pos["pelvis"] + side * (p.torso_width * 0.28 * s)
    pos["r_hip"] = pos["pelvis"] - side * (p.torso_width * 0.28 * s)
    angle: Dict[str, torch.Tensor] = {}  # absolute angle of the segment ending at each joint
    for joint, parent, rest, length in _LIMBS:
        sign = 1.0 if joint.startswith("l_") else -1.0  # 'l_' limbs on screen right, 'r_' mirrored
        a = angle.get(parent, lean) + sign * rest + offsets[joint]
        direction = torch.stack([torch.sin(a), torch.cos(a)], -1)
        pos[joint] = pos[parent] + direction * getattr(p, length) * s
        angle[joint] = a
    return torch.stack([pos[j] for j in JOINTS], 1)


def _segment_sdf(px: torch.Tensor, a: torch.Tensor, b: torch.Tensor, r: float) -> torch.Tensor:
    """Signed distance (pixels) of grid points ``px (H, W, 2)`` to capsules ``a -> b`` ``(F, 2)``."""
    pa = px[None] - a[:, None, None]
    ba = (b - a)[:, None, None]
    t = ((pa * ba).sum(-1) / (ba * ba).sum(-1).clamp_min(1e-9)).clamp(0, 1)
    return (pa - ba * t[..., None]).norm(dim=-1) - r


def _ellipse_sdf(px, centre, axis_u, ru, rv):
    d = px[None] - centre[:, None, None]
    u = (d * axis_u[:, None, None]).sum(-1)
    v = (d * torch.stack([-axis_u[:, 1], axis_u[:, 0]], -1)[:, None, None]).sum(-1)
    k = torch.sqrt((u / ru) ** 2 + (v / rv) ** 2)
    return (k - 1) * min(ru, rv)  # approximate, good enough for anti-aliased edges near the contour


def _render(p: Proportions, joints: torch.Tensor, size: Tuple[int, int], background, transparent: bool,
            stripes: bool) -> Tuple[torch.Tensor, torch.Tensor]:
    w, h = size
    s = float(min(w, h))
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")
    px = torch.stack([xs, ys], -1)
    J = {name: joints[:, i] for i, name in enumerate(JOINTS)}
    r = p.limb_radius * s
    parts = []  # (sdf, colour index), drawn in order: later ones on top
    for a, b in [("l_hip", "l_knee"), ("l_knee", "l_foot"), ("r_hip", "r_knee"), ("r_knee", "r_foot")]:
        parts.append((_segment_sdf(px, J[a], J[b], r * 1.15), 3))
    torso_axis = J["neck"] - J["pelvis"]
    torso_len = torso_axis.norm(dim=-1, keepdim=True)
    centre = (J["neck"] + J["pelvis"]) / 2
    u = torso_axis / torso_len
    parts.append((_ellipse_sdf(px, centre, u, float(p.torso_height * s * 0.62), float(p.torso_width * s * 0.5)), 0))
    for a, b in [("l_shoulder", "l_elbow"), ("l_elbow", "l_hand"), ("r_shoulder", "r_elbow"), ("r_elbow", "r_hand")]:
        parts.append((_segment_sdf(px, J[a], J[b], r), 2))
    head = (px[None] - J["head"][:, None, None]).norm(dim=-1) - p.head_radius * s
    parts.append((head, 1))
    cover = torch.zeros(joints.shape[0], h, w)
    rgb = torch.tensor(background, dtype=torch.float32).view(1, 3, 1, 1).expand(joints.shape[0], 3, h, w).clone()
    for sdf, ci in parts:
        a = (0.5 - sdf).clamp(0, 1)  # one-pixel anti-aliased edge
        colour = torch.tensor(p.colors[ci]).view(1, 3, 1, 1)
        if stripes and ci == 0:  # a texture, so that warping is visible in renders
            band = (torch.sin(ys / (s * 0.025)) > 0).float()[None, None]
            colour = colour * (0.8 + 0.2 * band)
        rgb = rgb * (1 - a[:, None]) + colour * a[:, None]
        cover = torch.maximum(cover, a)
    # outline: darken near the silhouette's edge, as cartoons are inked
    union = torch.stack([sdf for sdf, _ in parts]).amin(0)
    ink = ((union > -1.5) & (union < 0.0)).float()  # inside the silhouette, so masks include the outline
    rgb = rgb * (1 - 0.7 * ink[:, None])
    alpha = cover if transparent else torch.ones_like(cover)
    if transparent:
        rgb = torch.where(cover[:, None] > 0, rgb, torch.zeros_like(rgb))
    images = torch.cat([rgb, alpha[:, None]], 1).clamp(0, 1)
    return images, union < 0


def synthetic_cartoon(n_frames: int = 48, width: int = 256, height: int = 256, motion: str = "walk",
                      seed: int = 0, cycles: float = 1.0, transparent: bool = False,
                      background: Tuple[float, float, float] = (0.97, 0.96, 0.92)) -> SyntheticClip:
    """An articulated cartoon character performing ``motion``, with ground-truth joints.

    Args:
        n_frames: frames to generate (>= 2).
        width, height: frame size in pixels.
        motion: ``"walk"``, ``"wave"`` or ``"jump"``.
        seed: varies the proportions and the motion's phase.
        cycles: motion cycles over the clip.
        transparent: alpha is the character's coverage (else an opaque plain background).
        background: RGB in [0, 1] of the backdrop.

    Returns:
        :class:`SyntheticClip`.

    Example:
        >>> clip = synthetic_cartoon(n_frames=8, width=128, height=128)
        >>> clip.images.shape, clip.joints.shape
        (torch.Size([8, 4, 128, 128]), torch.Size([8, 15, 2]))
    """
    if n_frames < 2:
        raise InputError(f"n_frames: expected at least 2, got {n_frames}")
    if width < 32 or height < 32:
        raise InputError(f"width, height: expected at least 32 pixels, got {width}x{height}")
    p = _proportions(seed, "cartoon")
    phase = float(np.random.default_rng(seed + 1).uniform(0, 2 * math.pi)) if seed else 0.0
    t = torch.arange(n_frames, dtype=torch.float32) * (cycles / n_frames)
    joints = _skeleton(p, _angles(motion, t, phase), (width, height), n_frames)
    images, masks = _render(p, joints, (width, height), background, transparent, stripes=False)
    return SyntheticClip(images, masks, joints, list(JOINTS), 12.0)


class SyntheticCharacter(NamedTuple):
    """A target character at rest: ``image (4, H, W)`` RGBA (transparent background), ``mask (H, W)``,
    ``joints`` name -> (x, y) pixels."""

    image: torch.Tensor
    mask: torch.Tensor
    joints: Dict[str, Tuple[float, float]]


def synthetic_character(width: int = 256, height: int = 256, seed: int = 0) -> SyntheticCharacter:
    """A differently proportioned, differently coloured character in its rest pose (transparent PNG-like).

    Its joints have the same names as :func:`synthetic_cartoon`'s, so the two make a retargeting pair.
    """
    p = _proportions(seed, "target")
    zero = torch.zeros(1)
    offsets = {k: zero for k in ["l_elbow", "r_elbow", "l_hand", "r_hand", "l_knee", "r_knee", "l_foot",
                                 "r_foot", "bob", "sway", "lean"]}
    joints = _skeleton(p, offsets, (width, height), 1)
    images, masks = _render(p, joints, (width, height), (0.0, 0.0, 0.0), transparent=True, stripes=True)
    named = {name: (float(joints[0, i, 0]), float(joints[0, i, 1])) for i, name in enumerate(JOINTS)}
    return SyntheticCharacter(images[0], masks[0], named)
