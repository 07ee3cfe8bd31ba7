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
# The deformer's options, pinned: the clips are the harness's ground truth, and must not move when
# warp/'s defaults do (char6's table moved 3.35 -> 4.10 % with no harness edit when ARAP gained its
# area-weighted refinement).
ARAP_OPTIONS = {"iterations": 10, "flip_rounds": 12, "acceleration": "anderson", "energy": "area"}
JOINT_REGION = 0.05  # a joint's rigid region: this fraction of the drawing's larger side (geodesic radius)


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


def _star_rotations(paths: np.ndarray, names: List[str], parents: Dict[str, Optional[str]]) -> np.ndarray:
    """``(F, K)`` each joint's rotation from frame 0: the least-squares (Procrustes) rotation of the bones
    that meet at it (to its parent and to its children), so an elbow's region turns by a blend of the
    upper arm's and the forearm's turns and a hand's by the forearm's."""
    index = {n: k for k, n in enumerate(names)}
    angle = np.zeros(paths.shape[:2])
    for k, n in enumerate(names):
        nb = [index[m] for m in names if parents[m] == n] + ([index[parents[n]]] if parents[n] is not None else [])
        a = paths[0, nb] - paths[0, k]  # (B, 2) rest bones
        b = paths[:, nb] - paths[:, k:k + 1]  # (F, B, 2)
        cross = (a[None, :, 0] * b[..., 1] - a[None, :, 1] * b[..., 0]).sum(1)
        dot = (a[None] * b).sum(-1).sum(1)
        angle[:, k] = np.arctan2(cross, dot) if nb else 0.0
    return angle


def _region_handles(vertices: np.ndarray, faces: np.ndarray, n_joints: int, radius: float):
    """``(vertex, joint)`` pairs: the mesh vertices within ``radius`` of each joint vertex (0..n_joints-1)
    along the mesh's edges (not across a gap to another limb), each given to its nearest joint; a joint's
    radius is also capped at 0.45 of the distance to the nearest other joint, so regions never touch and
    every bone keeps a free stretch between its ends."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import dijkstra

    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    length = np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1)
    graph = sp.coo_matrix((length, (e[:, 0], e[:, 1])), shape=(len(vertices),) * 2).tocsr()
    graph = graph.maximum(graph.T)
    gap = np.linalg.norm(vertices[:n_joints, None] - vertices[None, :n_joints], axis=-1)
    np.fill_diagonal(gap, np.inf)
    limit = np.minimum(radius, 0.45 * gap.min(1)) if n_joints > 1 else np.full(1, radius)
    dist = dijkstra(graph, indices=np.arange(n_joints), limit=float(limit.max()))  # (J, V)
    dist = np.where(dist <= limit[:, None], dist, np.inf)
    owner = dist.argmin(0)
    reach = np.isfinite(dist.min(0))
    reach[:n_joints] = True
    owner[:n_joints] = np.arange(n_joints)
    verts = np.nonzero(reach)[0]
    return verts, owner[verts]


def _degree(name: str, parents) -> int:
    return sum(p == name for p in parents.values()) + (parents[name] is not None)


def drawn_clip(folder, n_frames: int = 48, motion: str = "moderate", style: str = "paper", seed: int = 0,
               max_size: Optional[int] = 320, margin: float = 0.25,
               joint_region: Optional[float] = JOINT_REGION) -> DrawnClip:
    """Deform an AnimatedDrawings character along known closed-loop joint swings and render it.

    Args:
        folder: the character folder.
        n_frames: F >= 2; frame 0 is the drawing as it is (the rest pose).
        motion: ``"moderate"`` or ``"large"`` (see ``swing_skeleton``).
        style: ``"paper"`` (its texture on a paper-like backdrop) or ``"flat"`` (one flat colour on white).
        seed: seed of the motion and of the backdrop.
        max_size: the drawing is scaled down so that its larger side is at most this (None: as is).
        margin: canvas border added on each side, as a fraction of the drawing's larger side.
        joint_region: each joint drives the drawing around it: the mesh vertices within this fraction of
            the drawing's larger side (along the mesh) move rigidly with the joint, turned by the bones
            that meet there (``_star_rotations``); ARAP fills in the rest. ``None`` or 0: the joints alone
            are point handles (the harness before issue 10's seventh round; ARAP then pulls a small tent
            round each, so an interior joint moves unlike the drawing around it).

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
    if joint_region is not None and not (isinstance(joint_region, (int, float)) and math.isfinite(joint_region)
                                         and joint_region >= 0):
        raise InputError(f"joint_region: expected a fraction of the drawing >= 0 (or None: point handles), "
                         f"got {joint_region!r}")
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
    if joint_region:
        rest = mesh.vertices.double().numpy()
        # a shared handle (a root on a hip) turns as the one of its joints that has more bones
        angle = np.zeros((n_frames, len(uniq)))
        joint_angle = _star_rotations(paths, names, dict(ch.parents))
        for u in range(len(uniq)):
            members = np.nonzero(inverse == u)[0]
            angle[:, u] = joint_angle[:, members[np.argmax([_degree(names[m], ch.parents) for m in members])]]
        hv, owner = _region_handles(rest, mesh.faces.numpy(), len(uniq), joint_region * max(h, w))
        c, s_ = np.cos(angle[:, owner]), np.sin(angle[:, owner])  # (F, Hn)
        d = rest[hv] - rest[owner]  # (Hn, 2) offset from the region's joint at rest
        region_paths = handle_paths[:, owner] + np.stack([c * d[:, 0] - s_ * d[:, 1], s_ * d[:, 0] + c * d[:, 1]], -1)
        handles, targets = torch.from_numpy(hv), torch.from_numpy(region_paths)
    else:
        handles, targets = torch.arange(len(uniq)), torch.from_numpy(handle_paths)
    arap = ARAPDeformer(mesh.vertices, mesh.faces, handles, **ARAP_OPTIONS)
    verts = arap.solve(targets)  # (F, V, 2)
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
