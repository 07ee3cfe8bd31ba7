"""Closed-loop clips of a real drawing with known key-point paths (the capture's evaluation harness).

An AnimatedDrawings character (``texture.png``, ``mask.png``, ``char_cfg.yaml``) is triangulated,
its joints become ARAP handles, and the drawing is deformed as-rigidly-as-possible along the
closed-loop joint swings of :func:`~torchretarget.synthetic.joint_motion.swing_skeleton`; each
frame is rendered either with the drawing's own texture on a paper-like backdrop (the pale
interior of a pencil drawing is then as light as the paper, the case a colour threshold misses)
or flat-coloured on white, like a cartoon. The rendered joints are the true key-point paths.

Convention: pixels, x right, y down; images ``(F, 3, H, W)`` in [0, 1].
"""
from __future__ import annotations

import math
from typing import Dict, List, NamedTuple, Optional

import numpy as np
import torch

from ..core.errors import InputError

__all__ = ["DrawnClip", "drawn_clip", "paper_backdrop", "STYLES"]

STYLES = ("paper", "flat")
_PAPER = (0.93, 0.91, 0.86)  # a light, warm paper colour
_FLAT_FILL = (0.86, 0.42, 0.25)


class DrawnClip(NamedTuple):
    """A rendered clip and its truth.

    Attributes:
        images: ``(F, 3, H, W)`` float32 frames.
        keypoints: ``(F, K, 2)`` float64 true joint positions (frame 0 = the drawing's joints, moved
            inside the mask where the file puts them outside it).
        names: the K joint names, in the file's order.
        masks: ``(F, H, W)`` bool true coverage (rendered alpha > 0.5).
        parents: the skeleton, joint name -> parent name (None for the root), as in ``char_cfg.yaml``.
    """

    images: torch.Tensor
    keypoints: torch.Tensor
    names: List[str]
    masks: torch.Tensor
    parents: Dict[str, Optional[str]]


def paper_backdrop(height: int, width: int, seed: int = 0) -> torch.Tensor:
    """``(3, H, W)`` a light paper colour with low-frequency shading and a fine grain, seeded."""
    from scipy.ndimage import gaussian_filter, zoom

    rng = np.random.default_rng(seed)
    coarse = rng.normal(size=(max(2, height // 32), max(2, width // 32)))
    shade = zoom(coarse, (height / coarse.shape[0], width / coarse.shape[1]), order=3)[:height, :width]
    shade = 0.015 * shade / max(float(np.abs(shade).max()), 1e-9)
    grain = 0.012 * gaussian_filter(rng.normal(size=(height, width)), 0.7)
    base = np.asarray(_PAPER)[:, None, None]
    img = np.clip(base + shade[None] + grain[None], 0.0, 1.0)
    return torch.from_numpy(img.astype(np.float32))


def _inside_joints(mask: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """Joints moved onto the nearest mask pixel at least 1.5 px inside where they are not already
    (some files put a joint a few pixels off the drawing)."""
    from scipy import ndimage

    inner = ndimage.binary_erosion(mask, iterations=2)
    if not inner.any():
        inner = mask
    _, (iy, ix) = ndimage.distance_transform_edt(~inner, return_indices=True)
    out = joints.copy()
    for k, (x, y) in enumerate(joints):
        r, c = int(round(y)), int(round(x))
        ok = 0 <= r < mask.shape[0] and 0 <= c < mask.shape[1] and inner[r, c]
        if not ok:
            r, c = min(max(r, 0), mask.shape[0] - 1), min(max(c, 0), mask.shape[1] - 1)
            out[k] = (ix[r, c], iy[r, c])
    return out


def drawn_clip(folder, n_frames: int = 48, motion: str = "moderate", style: str = "paper", seed: int = 0,
               max_size: Optional[int] = 320, margin: float = 0.25) -> DrawnClip:
    """Deform an AnimatedDrawings character along known closed-loop joint swings and render it.

    Args:
        folder: the character folder.
        n_frames: F >= 2; frame 0 is the drawing as it is (the rest pose).
        motion: ``"moderate"`` or ``"large"`` (see ``swing_skeleton``).
        style: ``"paper"`` (its texture on a paper-like backdrop) or ``"flat"`` (one flat colour on white).
        seed: seed of the motion and of the backdrop.
        max_size: the drawing is scaled down so that its larger side is at most this (None: as is).
        margin: canvas border added on each side, as a fraction of the drawing's larger side.

    Returns:
        :class:`DrawnClip`.
    """
    from PIL import Image

    from ..io.characters import read_animated_drawing
    from ..mesh2d.triangulate import triangulate_silhouette
    from ..render.texture import render_textured
    from ..warp.arap import ARAPDeformer
    from .joint_motion import swing_skeleton

    if style not in STYLES:
        raise InputError(f"style: expected one of {', '.join(STYLES)}, got {style!r}")
    ch = read_animated_drawing(folder)
    tex = np.asarray(Image.open(ch.image).convert("RGB"), dtype=np.float32) / 255.0
    mask = np.asarray(Image.open(ch.mask).convert("L")) > 127
    names = list(ch.joints)
    joints = np.array([ch.joints[n] for n in names], dtype=np.float64)
    h, w = mask.shape
    s = 1.0 if max_size is None or max(h, w) <= max_size else max_size / max(h, w)
    if s != 1.0:
        hs, ws = int(round(h * s)), int(round(w * s))
        tex = np.asarray(Image.fromarray((tex * 255).astype(np.uint8)).resize((ws, hs), Image.BILINEAR),
                         dtype=np.float32) / 255.0
        mask = np.asarray(Image.fromarray(mask.astype(np.uint8) * 255).resize((ws, hs), Image.BILINEAR)) > 127
        joints = (joints + 0.5) * np.array([ws / w, hs / h]) - 0.5
        h, w = hs, ws
    from scipy import ndimage
    labels, n = ndimage.label(mask)
    if n > 1:  # the drawing's main piece (the triangulation meshes only it)
        mask = labels == 1 + int(np.argmax(np.bincount(labels.ravel())[1:]))
    joints = _inside_joints(mask, joints)
    pad = int(math.ceil(margin * max(h, w)))
    H, W = h + 2 * pad, w + 2 * pad
    # joints that share a location (root on hip) are one handle
    uniq, inverse = np.unique(np.round(joints, 6), axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    mesh = triangulate_silhouette(torch.from_numpy(mask), points=torch.from_numpy(uniq))
    paths = swing_skeleton({nm: tuple(joints[k]) for k, nm in enumerate(names)}, ch.parents, n_frames=n_frames,
                           motion=motion, seed=seed).numpy() + pad  # (F, K, 2) on the canvas
    handle_paths = np.zeros((n_frames, len(uniq), 2))
    handle_paths[:, inverse] = paths  # shared joints move together (bone lengths 0 stay 0)
    arap = ARAPDeformer(mesh.vertices, mesh.faces, torch.arange(len(uniq)))
    verts = arap.solve(torch.from_numpy(handle_paths))  # (F, V, 2)
    truth = verts[:, torch.from_numpy(inverse)].to(torch.float64)
    if style == "paper":
        colour = torch.from_numpy(tex).permute(2, 0, 1)
        background = paper_backdrop(H, W, seed)
    else:
        colour = torch.tensor(_FLAT_FILL, dtype=torch.float32)[:, None, None].expand(3, h, w)
        background = (1.0, 1.0, 1.0)
    rgba = torch.cat([colour, torch.from_numpy(mask.astype(np.float32))[None]], 0)
    coverage = render_textured(torch.cat([torch.ones(3, h, w), rgba[3:]], 0), mesh.vertices, mesh.faces, verts,
                               size=(H, W), background=(0.0, 0.0, 0.0))[:, 0] > 0.5
    images = render_textured(rgba, mesh.vertices, mesh.faces, verts, size=(H, W), background=background)
    return DrawnClip(images=images.clamp(0, 1).to(torch.float32), keypoints=truth, names=names, masks=coverage,
                     parents=dict(ch.parents))
