"""The retargeting half of ``task: cartoon``: captured key-points drive a new character.

Target image -> silhouette -> quality mesh with the key-points as vertices -> motion mapping ->
Igarashi ARAP for all frames at once -> texture-mapped frames, animations, the TPS baseline and
distortion metrics. :func:`retarget_capture` is called by the cartoon pipeline after capture.

``retarget.npz`` holds ``rest_vertices (V, 2)`` (target image pixels), ``faces (T, 3)``,
``vertices (F, V, 2)`` (canvas pixels: target image pixels shifted by ``render.margin``),
``handle_vertices (K,)`` int64 (the vertex index of each key-point, in ``keypoint_names`` order;
key-points inserted as mesh vertices, so ``vertices[:, handle_vertices]`` are the handles),
``handle_positions (F, K, 2)`` (the handles' targets, canvas pixels), ``keypoint_names (K,)``,
``triangle_weights (T,)`` (rigidity) and, with the baseline, ``baseline_vertices (F, V, 2)``.
"""
from __future__ import annotations

import functools
import logging
import pathlib
import tempfile
from typing import Dict, List, Optional, Tuple

import numpy as np
import torch

from ..config.cartoon_target import TargetSection
from ..core.checks import as_tensor, check_shape
from ..core.errors import InputError, OutputError
from ..io.animation import to_uint8_frames, write_gif, write_mp4, write_png_frames
from ..io.files import write_npz
from ..io.images import load_image, load_mask


# the synthetic character's bones (torchretarget.synthetic.cartoon builds its joints along these)
SYNTHETIC_PARENTS: Dict[str, Optional[str]] = {
    "pelvis": None, "neck": "pelvis", "head": "neck", "l_shoulder": "neck", "l_elbow": "l_shoulder",
    "l_hand": "l_elbow", "r_shoulder": "neck", "r_elbow": "r_shoulder", "r_hand": "r_elbow", "l_hip": "pelvis",
    "l_knee": "l_hip", "l_foot": "l_knee", "r_hip": "pelvis", "r_knee": "r_hip", "r_foot": "r_knee"}


class Target:
    """A loaded target: ``image (4, H, W)`` float RGBA, ``mask (H, W)`` bool, ``keypoints`` name -> (x, y),
    ``parents`` name -> parent name (the skeleton, empty when unknown)."""

    def __init__(self, image: torch.Tensor, mask: torch.Tensor, keypoints: Dict[str, Tuple[float, float]],
                 parents: Optional[Dict[str, Optional[str]]] = None,
                 joints: Optional[Dict[str, Tuple[float, float]]] = None):
        self.image, self.mask, self.keypoints = image, mask, keypoints
        self.parents = dict(parents or {})
        self.joints = dict(joints if joints is not None else keypoints)  # every joint of the skeleton, at rest


@functools.lru_cache(maxsize=4)
def _synthetic_target(seed: int):
    from ..synthetic.cartoon import synthetic_character
    ch = synthetic_character(seed=seed)
    return ch.image.to(torch.float32), ch.mask.to(torch.bool), dict(ch.joints)


def _skimage_horse():
    """scikit-image's horse (the horse is the False pixels), painted chestnut with a darker mane line."""
    import skimage.data
    mask = torch.from_numpy(~skimage.data.horse())
    H, W = mask.shape
    ys = torch.arange(H, dtype=torch.float32)[:, None].expand(H, W)
    shade = 0.85 + 0.15 * torch.cos(ys / H * 3.0)  # a soft vertical gradient so warping shows
    rgb = torch.stack([0.55 * shade, 0.32 * shade, 0.18 * shade])
    image = torch.cat([rgb * mask, mask[None].float()], 0)
    return image, mask


def load_target(target: TargetSection) -> Target:
    """Read the target image and find its silhouette (or generate the synthetic character).

    Raises:
        InputError: unreadable files, mismatched mask size, no silhouette found.
    """
    image_path, mask_path, keypoints = target.image, target.mask, dict(target.keypoints)
    parents: Dict[str, Optional[str]] = {}
    joints = None
    if target.character is not None:
        from ..io.characters import read_animated_drawing

        ch = read_animated_drawing(target.character)
        image_path, mask_path = image_path or ch.image, mask_path or ch.mask
        keypoints = {**ch.joints, **keypoints}
        parents, joints = dict(ch.parents), dict(ch.joints)
    if target.skeleton:
        parents = dict(target.skeleton)
    if image_path is None and target.builtin == "skimage_horse":
        image, mask = _skimage_horse()
        return Target(image, mask, keypoints, parents, joints)
    if image_path is None:
        image, mask, joints = _synthetic_target(target.synthetic_seed)
        kps = dict(target.keypoints) if target.keypoints else dict(joints)
        return Target(image.clone(), mask.clone(), kps, parents or dict(SYNTHETIC_PARENTS))
    img = load_image(image_path, key="target.image")
    has_alpha = bool((img[3] < 0.999).any())
    method = target.silhouette
    if method == "auto":
        method = "mask" if mask_path is not None else "alpha" if has_alpha else "background"
    H, W = img.shape[1:]
    if method == "mask":
        if mask_path is None:
            raise InputError("target.mask: required for silhouette 'mask', got null")
        mask = load_mask(mask_path, threshold=target.threshold, key="target.mask")
        if mask.shape != (H, W):
            raise InputError(f"target.mask: expected the image's size {H}x{W}, got {mask.shape[0]}x{mask.shape[1]}")
    elif method == "alpha":
        if not has_alpha:
            raise InputError(f"target.image: silhouette 'alpha' needs an image with transparency, {image_path} "
                             f"is opaque everywhere")
        mask = img[3] > target.threshold
    else:
        rgb = img[:3]
        border = torch.cat([rgb[:, 0], rgb[:, -1], rgb[:, :, 0], rgb[:, :, -1]], 1)  # (3, perimeter)
        bg = border.median(1).values
        mask = (rgb - bg[:, None, None]).norm(dim=0) / 3 ** 0.5 > target.threshold
        from scipy import ndimage
        mask = torch.from_numpy(ndimage.binary_fill_holes(ndimage.binary_opening(mask.numpy(), iterations=1)))
    if not bool(mask.any()):
        raise InputError(f"target.image: no silhouette found in {image_path} (method '{method}', threshold "
                         f"{target.threshold}): every pixel is background")
    if img.shape[0] == 3:
        img = torch.cat([img, torch.ones(1, H, W)], 0)
    if method != "alpha":
        img = img.clone()
        img[3] = mask.to(torch.float32)  # the texture's coverage is the silhouette
    return Target(img, mask, keypoints, parents, joints)


def match_names(source_names: List[str], target_names: List[str]) -> List[str]:
    """Check that source and target mark the same key-points; returns the source's order.

    Raises:
        InputError: naming the key-points missing on either side.
    """
    src, tgt = list(source_names), list(target_names)
    missing = [n for n in src if n not in tgt]
    extra = [n for n in tgt if n not in src]
    if missing or extra or len(src) != len(tgt):
        parts = []
        if missing:
            parts.append(f"missing on the target: {missing}")
        if extra:
            parts.append(f"not in the source: {extra}")
        raise InputError(f"target.keypoints: expected the source's {len(src)} key-point names, got {len(tgt)} "
                         f"({'; '.join(parts) or 'repeated names'})")
    return src


def triangle_weights(target: TargetSection, rest: torch.Tensor, faces: torch.Tensor, names: List[str],
                     keypoints: torch.Tensor) -> torch.Tensor:
    """``(T,)`` rigidity per triangle from ``target.arap`` (nearest key-point, then polygons)."""
    cen = rest[faces].mean(1)
    w = torch.ones(faces.shape[0], dtype=torch.float64)
    if target.arap.rigidity:
        nearest = torch.cdist(cen, keypoints.to(cen.dtype)).argmin(1)
        for name, value in target.arap.rigidity.items():
            if name not in names:
                raise InputError(f"target.arap.rigidity.{name}: not a key-point name ({names})")
            w[nearest == names.index(name)] = float(value)
    if target.arap.regions:
        from matplotlib.path import Path
        for region in target.arap.regions:
            inside = torch.from_numpy(Path(np.asarray(region.polygon)).contains_points(cen.numpy()))
            w[inside] = float(region.weight)
    return w


def _composite(images: torch.Tensor) -> torch.Tensor:
    """``(F, 3, H, W)`` from RGBA or RGB frames, alpha over white."""
    if images.shape[1] == 4:
        a = images[:, 3:]
        return images[:, :3] * a + (1 - a)
    return images[:, :3]


def _side_by_side(left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
    import torch.nn.functional as F
    H = right.shape[-2]
    if left.shape[-2] != H:
        w = max(1, round(left.shape[-1] * H / left.shape[-2]))
        left = F.interpolate(left, size=(H, w), mode="bilinear", align_corners=False, antialias=True)
    gap = torch.ones(left.shape[0], 3, H, 4)
    return torch.cat([left.clamp(0, 1), gap, right], -1)


def retarget_capture(target: TargetSection, capture, source_images, out_dir, log: Optional[logging.Logger] = None,
                     fps: float = 12.0, progress: bool = False, gif_workers: Optional[int] = None) -> dict:
    """Retarget a capture onto the target character and write its outputs into ``out_dir``.

    Args:
        target: the config's ``target`` section.
        capture: a :class:`~torchretarget.track.result.CaptureResult` (key-points ``(F, K, 2)`` and names).
        source_images: ``(F, 3 or 4, H, W)`` source frames in [0, 1] (for the side-by-side animation).
        out_dir: folder to write into (the run folder).
        log: logger for progress lines.
        fps: frame rate of the written animations.
        progress: show a progress bar while rendering.
        gif_workers: threads quantising each GIF's frames (:func:`~torchretarget.io.animation.write_gif`'s
            ``workers``; None: two where a core is free).

    Returns:
        The metrics dict: ``arap`` and (with the baseline) ``baseline`` distortion reports, mesh sizes
        and the motion scale.

    Writes:
        ``retarget.npz`` (see the module docstring), ``frames/frame_NNNN.png``, ``animation.gif``,
        ``animation.mp4``, ``side_by_side.gif``, ``debug_overlay.gif`` and ``baseline.gif``.

    Raises:
        InputError: no silhouette, key-point names that differ, a key-point outside the target shape,
            a degenerate mesh. OutputError: an unwritable ``out_dir``.
    """
    from ..mesh2d.motion import (bone_report, chain_reach, map_motion, map_skeleton_motion, motion_scale,
                                 skeleton_parents)

    log = log or logging.getLogger("torchretarget.retarget")
    out_dir = pathlib.Path(out_dir)
    try:  # fail before any work when the folder cannot be written
        out_dir.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out_dir):
            pass
    except OSError as exc:
        raise OutputError(f"{out_dir}: cannot write the retargeting outputs here ({exc.strerror or exc})") from None
    src_kp = as_tensor(capture.keypoints, "capture.keypoints").to(torch.float64)
    F_, K = check_shape(src_kp, "capture.keypoints", ("F", "K", 2)).values()
    src_names = list(capture.keypoint_names)
    if len(src_names) != K:
        raise InputError(f"capture.keypoint_names: expected {K} names, got {len(src_names)}")
    images = as_tensor(source_images, "source_images", dtype=torch.float32)
    check_shape(images, "source_images", (F_, None, "H", "W"))

    tg = load_target(target)
    if target.character is not None:  # a character's joints: those the source marks
        tg.keypoints = {n: p for n, p in tg.keypoints.items() if n in src_names}
    names = match_names(src_names, list(tg.keypoints))
    kp = torch.tensor([tg.keypoints[n] for n in names], dtype=torch.float64)  # (K, 2) target image pixels
    H, W = tg.mask.shape
    for n, (x, y) in zip(names, kp.tolist()):
        xi, yi = int(round(x)), int(round(y))
        if not (0 <= xi < W and 0 <= yi < H) or not bool(tg.mask[yi, xi]):
            raise InputError(f"target.keypoints.{n}: expected inside the target shape, got [{x:g}, {y:g}] "
                             f"({'outside the image' if not (0 <= xi < W and 0 <= yi < H) else 'a background pixel'})")
    pose = None
    if target.pose:
        pose = kp.clone()
        for n, xy in target.pose.items():
            if n not in names:
                raise InputError(f"target.pose.{n}: not a key-point name ({names})")
            pose[names.index(n)] = torch.tensor(xy, dtype=torch.float64)
    scale = target.motion_scale if target.motion_scale is not None else motion_scale(src_kp[0], kp)
    positions = {**tg.joints, **{n: tuple(p) for n, p in zip(names, kp.tolist())}}
    mapping = target.motion.mapping
    if mapping == "auto":
        mapping = "skeleton" if tg.parents else "displacement"
    if mapping == "skeleton":
        if not tg.parents:
            raise InputError("target.motion.mapping: 'skeleton' needs the target's bones (target.skeleton, or a "
                             "target.character folder), got none")
        bone_parents = skeleton_parents(names, tg.parents, positions)
        reach = chain_reach(names, tg.parents, positions)
        paths = map_skeleton_motion(src_kp, kp, bone_parents, scale=scale, pose=pose, stretch=target.motion.stretch,
                                    reach=reach)  # (F, K, 2) image pixels
    else:
        bone_parents = skeleton_parents(names, tg.parents, positions) if tg.parents else None
        reach = chain_reach(names, tg.parents, positions) if tg.parents else None
        paths = map_motion(src_kp, kp, scale=scale, pose=pose)  # (F, K, 2) target image pixels
    metrics = {"motion_scale": float(scale),
               "motion": {"mapping": mapping,
                          **(bone_report(paths, bone_parents, src_kp, [r is not None for r in reach])
                             if bone_parents is not None else {})}}
    metrics.update(deform_and_render(target, tg, names, kp, paths, bone_parents, _composite(images), out_dir, log,
                                     fps, progress, gif_workers=gif_workers))
    return metrics


def deform_and_render(target, tg: Target, names: List[str], kp: torch.Tensor, paths: torch.Tensor,
                      bone_parents: Optional[List[int]], left_frames: Optional[torch.Tensor], out_dir: pathlib.Path,
                      log: logging.Logger, fps: float, progress: bool = False, canvas: Optional[tuple] = None,
                      npz_extra: Optional[dict] = None, gif_workers: Optional[int] = None) -> dict:
    """The character's half of a retargeting, shared by ``task: cartoon`` and ``task: motion_to_drawing``:
    mesh the silhouette with the key-points as vertices, solve the ARAP deformation for every frame on
    one factorisation, render, and write the outputs (see the module docstring).

    Args:
        target: a section with ``mesh``, ``arap``, ``render`` and ``baseline`` (:class:`TargetSection`'s).
        tg: the loaded character; names, kp ``(K, 2)``: its key-points; paths ``(F, K, 2)`` their targets
            (image pixels); bone_parents: ``(K,)`` parent indices or None (layering, metrics).
        left_frames: ``(F, 3, h, w)`` the left half of ``side_by_side.gif`` (scaled to the canvas height); None
            when ``render.side_by_side`` is off.
        canvas: optional ``(origin (x, y), (H, W))``: the drawn window in image pixels; default the image
            with ``render.margin`` on every side.
        npz_extra: more arrays for ``retarget.npz``.
        gif_workers: the GIF writer's ``workers`` (None: two threads where a core is free).

    Returns:
        The metrics: mesh sizes, ``arap`` distortion, ``refinement``, ``baseline``, ``timings``.
    """
    import time
    from ..mesh2d.motion import skeleton_layers
    from ..mesh2d.triangulate import triangulate_silhouette
    from ..render.mesh_overlay import draw_mesh_overlay
    from ..render.texture import TextureRenderer
    from ..warp.arap import ARAPDeformer
    from ..warp.baseline import tps_baseline
    from ..warp.distortion import distortion_report

    F_, K = paths.shape[:2]
    timings = {}
    t0 = time.perf_counter()
    # coincident key-points (e.g. root and hip) share one vertex
    uniq, group = torch.unique(kp, dim=0, return_inverse=True)
    try:
        mesh = triangulate_silhouette(tg.mask, tolerance=target.mesh.tolerance, max_edge=target.mesh.max_edge,
                                      min_angle=target.mesh.min_angle, holes=target.mesh.holes, points=uniq)
    except InputError as exc:
        msg = str(exc)
        for i in range(len(uniq)):  # name the key-point rather than its index
            if msg.startswith(f"points[{i}]"):
                n = names[int(torch.nonzero(group == i)[0])]
                raise InputError(f"target.keypoints.{n}: expected inside the target shape, got {kp[names.index(n)].tolist()} "
                                 "(outside the meshed outline; move it inwards or lower target.mesh.tolerance)") from None
        raise InputError(f"target: cannot triangulate the silhouette: {msg}") from None
    rest, faces = mesh.vertices, mesh.faces
    handle_vertices = group.clone()  # uniq point i is vertex i of the mesh
    log.info("target mesh: %d vertices, %d triangles, %d handles", rest.shape[0], faces.shape[0], len(uniq))

    weights = triangle_weights(target, rest, faces, names, kp)
    # one target per unique handle: the mean over coincident key-points
    uq_paths = torch.zeros(F_, len(uniq), 2, dtype=torch.float64).index_add_(1, group, paths)
    uq_paths /= torch.bincount(group, minlength=len(uniq)).to(torch.float64)[None, :, None]

    timings["mesh_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    arap = ARAPDeformer(rest, faces, torch.arange(len(uniq)), weights=weights, iterations=target.arap.iterations,
                        flip_rounds=target.arap.flip_rounds, acceleration=target.arap.acceleration,
                        energy=target.arap.energy)
    timings["factor_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    sol = arap.solve_report(uq_paths)
    verts = sol.vertices  # (F, V, 2)
    timings["solve_s"] = time.perf_counter() - t0
    log.info("ARAP: %d frames solved (%d refinement iterations)", F_, target.arap.iterations)
    metrics = {"n_vertices": rest.shape[0], "n_triangles": faces.shape[0], "n_handles": len(uniq),
               "arap": distortion_report(verts, rest, faces, torch.arange(len(uniq)), uq_paths),
               "refinement": {"iterations": target.arap.iterations,
                              "energy_per_iteration": sol.energy.sum(1).tolist(),
                              "flipped_before_guard": sol.flipped_before_guard.tolist(),
                              "flip_guard_frames": sol.guarded_frames,
                              "flip_guard_unresolved_frames": sol.unresolved_frames}}
    if sol.unresolved_frames:
        log.warning("ARAP: inverted triangles remain on frames %s (up to %d); the flip guard's %d rounds could not "
                    "remove them (raise target.arap.flip_rounds, or ease the pose)", sol.unresolved_frames,
                    int(sol.flipped.max()), target.arap.flip_rounds)
    elif sol.guarded_frames:
        log.info("ARAP: the flip guard removed inverted triangles on frames %s", sol.guarded_frames)
    base = None
    if target.baseline:
        if len(uniq) >= 3:
            base = tps_baseline(rest, uniq, uq_paths)
            metrics["baseline"] = distortion_report(base, rest, faces, torch.arange(len(uniq)), uq_paths)
            a, b = metrics["arap"]["arap_energy_mean"], metrics["baseline"]["arap_energy_mean"]
            metrics["arap_vs_baseline_energy_ratio"] = a / b if b > 0 else None
        else:
            log.warning("baseline skipped: a TPS needs at least 3 distinct key-points, got %d", len(uniq))

    H, W = tg.mask.shape
    m = target.render.margin
    if canvas is None:
        canvas = ((-m, -m), (H + 2 * m, W + 2 * m))
    shift = -torch.tensor(canvas[0], dtype=torch.float64)
    canvas = tuple(int(c) for c in canvas[1])
    bg = torch.tensor(target.render.background, dtype=torch.float32)
    if target.render.background_image is not None:
        import torch.nn.functional as Fn
        t = load_image(target.render.background_image, key="target.render.background_image")[:3]
        bg = Fn.interpolate(t[None], size=canvas, mode="bilinear", align_corners=False, antialias=True)[0]

    def render(v: torch.Tensor) -> torch.Tensor:
        """``(F, 4, H, W)`` RGBA frames (transparent background), in chunks (the progress bar's steps) drawn by
        one renderer: the texture's set-up is paid once per clip."""
        out = []
        from tqdm import tqdm
        chunks = range(0, F_, 16)
        for s in tqdm(chunks, desc="render", disable=not progress, leave=False):
            out.append(renderer.render(v[s:s + 16] + shift, size=canvas, background=None))
        return torch.cat(out)

    def over_background(rgba: torch.Tensor) -> torch.Tensor:
        a = rgba[:, 3:]
        back = bg.view(1, 3, 1, 1) if bg.dim() == 1 else bg[None]
        return (rgba[:, :3] * a + (1 - a) * back).clamp(0, 1)

    priority = None
    for n in target.render.depth:
        if n not in names:
            raise InputError(f"target.render.depth.{n}: not a key-point name ({names})")
    if target.render.layers == "skeleton" and (bone_parents is not None or target.render.depth):
        priority = skeleton_layers(rest, faces, kp, bone_parents if bone_parents is not None else [-1] * K,
                                   {names.index(n): v for n, v in target.render.depth.items()})
    t0 = time.perf_counter()
    renderer = TextureRenderer(tg.image, rest, faces, supersample=target.render.supersample, priority=priority)
    rgba = render(verts)
    timings["render_s"] = time.perf_counter() - t0
    frames = over_background(rgba)
    write_npz(out_dir / "retarget.npz", rest_vertices=rest, faces=faces, vertices=verts + shift,
              handle_vertices=handle_vertices, handle_positions=paths + shift, keypoint_names=np.array(names),
              triangle_weights=weights, **({"baseline_vertices": base + shift} if base is not None else {}),
              **({"triangle_layers": priority} if priority is not None else {}), **(npz_extra or {}))
    frames8 = to_uint8_frames(frames)  # once for the three writers below
    if target.render.png_frames:
        write_png_frames(out_dir / "frames", frames8)
    write_gif(out_dir / "animation.gif", frames8, fps=fps, workers=gif_workers)
    if target.render.mp4:
        write_mp4(out_dir / "animation.mp4", frames8, fps=fps)
    if target.render.side_by_side:
        write_gif(out_dir / "side_by_side.gif", _side_by_side(left_frames, frames), fps=fps, workers=gif_workers)
    if target.render.debug_overlay:
        overlay = draw_mesh_overlay(frames, verts + shift, faces, (verts + shift)[:, handle_vertices],
                                    targets=paths + shift)
        write_gif(out_dir / "debug_overlay.gif", overlay, fps=fps, workers=gif_workers)
    if target.render.spritesheet:
        from ..render.spritesheet import write_spritesheet
        write_spritesheet(out_dir / "spritesheet.png", rgba, fps=fps, columns=target.render.spritesheet_columns)
    if base is not None:
        write_gif(out_dir / "baseline.gif", over_background(render(base)), fps=fps, workers=gif_workers)
    log.info("retarget: ARAP energy %.4g (baseline %s), flipped triangles max %d",
             metrics["arap"]["arap_energy_mean"],
             f"{metrics['baseline']['arap_energy_mean']:.4g}" if "baseline" in metrics else "off",
             metrics["arap"]["flipped_triangles_max"])
    metrics["timings"] = timings
    return metrics
