"""``task: motion_to_drawing``: a BVH clip animates an AnimatedDrawings character through our ARAP.

BVH (io.bvh) -> joint mapping (mocap.mapping, overrides from ``motion.mapping``) -> frame range and
resampling to ``motion.fps`` -> projection of bone directions on the drawing's plane
(mocap.projection) -> the character's handles per frame -> mesh, one-factorisation ARAP, render
(:func:`~torchretarget.pipelines.cartoon_retarget.deform_and_render`, shared with ``task: cartoon``).

Writes ``animation.gif``, ``animation.mp4``, ``side_by_side.gif`` (the projected BVH skeleton | the
drawing), ``retarget.npz`` (the cartoon target's arrays, plus ``mapping_character`` / ``mapping_bvh``
(K,) (``""``: follows its parent), ``bvh_skeleton`` (F, J, 2) canvas pixels, ``bvh_parents`` (J,),
``bone_planes`` (K,)), ``metrics.json`` and the frames, debug overlay and sprite sheet the render
section asks for.
"""
from __future__ import annotations

import time
from types import SimpleNamespace
from typing import Dict, List

import numpy as np
import torch

from ..core.errors import ConfigError, InputError
from ..io.files import write_json


def drive(cfg, log) -> SimpleNamespace:
    """Everything before the mesh: the BVH read, mapped, resampled and projected; returns ``bvh``, ``tg``
    (the character), ``names``, ``par``, ``rest`` ``(K, 2)``, ``mapping``, ``source``, ``proj``
    (:class:`~torchretarget.mocap.projection.Projection`), ``fps``, ``scale``, ``up`` (its name),
    ``bvh_2d`` ``(F, J, 2)`` the whole BVH skeleton in drawing pixels, ``timings``."""
    from ..config.cartoon_target import TargetSection
    from ..io.bvh import load_bvh
    from ..mocap.mapping import load_joint_overrides, map_joints
    from ..mocap.projection import axis_vector, detect_up, hip_height_scale, project_motion, project_points
    from ..mocap.clip import heading_pairs, resample
    from .cartoon_retarget import load_target

    timings = {}
    t0 = time.perf_counter()
    bvh = load_bvh(cfg.motion.bvh)
    ch = cfg.character
    tg = load_target(TargetSection(character=ch.folder))
    names: List[str] = list(tg.joints)
    par = [names.index(tg.parents[n]) if tg.parents.get(n) is not None else -1 for n in names]
    rest = torch.tensor([tg.joints[n] for n in names], dtype=torch.float64)  # (K, 2) drawing pixels
    timings["load_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    overrides = None
    if cfg.motion.mapping is not None:
        overrides = load_joint_overrides(cfg.motion.mapping, list(bvh.names), names)
    mapping = map_joints(bvh, names, [names[p] if p >= 0 else None for p in par],
                         char_positions={n: tg.joints[n] for n in names}, overrides=overrides)
    source = [bvh.index(mapping.joints[n]) if mapping.joints.get(n) is not None else -1 for n in names]
    log.info("joint mapping:\n%s", mapping.describe())
    if all(s < 0 for s in source):
        raise InputError(f"motion.mapping: no character joint of {ch.folder} maps to a joint of {cfg.motion.bvh}")
    timings["mapping_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    P, fps = resample(bvh, cfg.motion.start, cfg.motion.stop, cfg.motion.fps)
    P = torch.from_numpy(P)
    bvh_rest = torch.from_numpy(bvh.rest_positions())
    root = par.index(-1)
    has_child = set(p for p in par if p >= 0)
    feet = [k for k in range(len(names)) if k not in has_child and source[k] >= 0 and rest[k, 1] > rest[root, 1]]
    up_name = cfg.motion.up
    if up_name == "auto":
        up_name = detect_up(bvh_rest, source[root] if source[root] >= 0 else 0, [source[k] for k in feet])
    up = axis_vector(up_name)
    left, right = heading_pairs(names, source, list(bvh.names))
    pr = cfg.projection
    planes, groups = [pr.method] * len(names), [0] * len(names)
    for i, g in enumerate(pr.groups):
        for j in g.joints:
            if j not in names:
                raise ConfigError(f"projection.groups[{i}].joints: {j!r} is not a joint of {ch.folder} "
                                  f"({', '.join(names)})")
            planes[names.index(j)], groups[names.index(j)] = g.method, i + 1
    scale = pr.root_scale if pr.root_scale is not None else hip_height_scale(rest, par, P[0], source, up)
    proj = project_motion(P, rest, par, source, planes=planes, groups=groups, up=up, scale=scale, left=left,
                          right=right, facing=cfg.motion.facing, reference=pr.reference, rest_positions=bvh_rest,
                          foreshortening=pr.foreshortening, min_length=pr.min_length, hold_below=pr.hold_below,
                          root_motion=pr.root_motion, ground=pr.ground)
    handles = proj.handles
    F_ = handles.shape[0]
    # the whole BVH skeleton for the side-by-side: each joint on the plane of the character bone it drives
    # (else its parent's), at the character's scale, following the character's root
    bplane = [None] * len(bvh.names)
    for k, s in enumerate(source):
        if s >= 0:
            bplane[s] = proj.planes[k]
    for j, p in enumerate(bvh.parents):
        if bplane[j] is None:
            bplane[j] = bplane[p] if p >= 0 else proj.planes[root]
    bvh_2d = torch.stack([project_points(proj.local[:, j], bplane[j]) for j in range(len(bvh.names))], 1)
    bvh_2d = bvh_2d * scale + handles[:, root][:, None]
    timings["projection_s"] = time.perf_counter() - t0
    log.info("projection: %d frames at %g fps, up %s, planes %s, %.3g pixels per BVH unit", F_, fps, up_name,
             dict(zip(names, proj.planes)), scale)

    return SimpleNamespace(bvh=bvh, tg=tg, names=names, par=par, rest=rest, mapping=mapping, source=source,
                           proj=proj, fps=fps, scale=scale, up=up_name, bvh_2d=bvh_2d, timings=timings)


def run(cfg, out_dir, log) -> Dict:
    from ..render.overlay import skeleton_frames
    from .cartoon_retarget import deform_and_render

    d = drive(cfg, log)
    bvh, tg, names, par, rest, mapping, source = d.bvh, d.tg, d.names, d.par, d.rest, d.mapping, d.source
    proj, fps, scale, up_name, bvh_2d, timings = d.proj, d.fps, d.scale, d.up, d.bvh_2d, d.timings
    ch = cfg.character
    handles = proj.handles
    F_ = handles.shape[0]
    H, W = tg.mask.shape
    m = ch.render.margin
    if ch.canvas == "fit":
        ys, xs = torch.nonzero(tg.mask, as_tuple=True)
        # the drawing beyond its joints, on every side (a limb turned sideways carries its end along)
        pad = torch.cat([rest.amin(0) - torch.stack([xs.min(), ys.min()]).double(),
                         torch.stack([xs.max(), ys.max()]).double() - rest.amax(0)]).max()
        lo_pad = hi_pad = pad
        lo = torch.minimum(handles.reshape(-1, 2).amin(0) - lo_pad, torch.zeros(2, dtype=torch.float64))
        hi = torch.maximum(handles.reshape(-1, 2).amax(0) + hi_pad, torch.tensor([W - 1.0, H - 1.0]).double())
        lo, hi = (lo - m).floor(), (hi + m).ceil()
        canvas = ((float(lo[0]), float(lo[1])), (int(hi[1] - lo[1]) + 1, int(hi[0] - lo[0]) + 1))
    else:
        canvas = ((-m, -m), (H + 2 * m, W + 2 * m))
    origin = torch.tensor(canvas[0], dtype=torch.float64)
    # the skeleton panel of side_by_side.gif only (F canvas-sized frames: not drawn when that GIF is off)
    left_frames = (skeleton_frames(bvh_2d - origin, [int(p) for p in bvh.parents], canvas[1], ch.skeleton_width)
                   if ch.render.side_by_side else None)
    npz_extra = {"mapping_character": np.array(names),
                 "mapping_bvh": np.array([mapping.joints.get(n) or "" for n in names]),
                 "bvh_skeleton": bvh_2d - origin, "bvh_parents": np.asarray(bvh.parents),
                 "bone_planes": np.array(proj.planes)}
    out = deform_and_render(ch, tg, names, rest, handles, par, left_frames, out_dir, log, fps,
                            progress=cfg.run.progress, canvas=canvas, npz_extra=npz_extra,
                            gif_workers=cfg.run.threads or None)
    timings.update(out.pop("timings"))

    bones = [k for k in range(len(names)) if par[k] >= 0 and float((rest[k] - rest[par[k]]).norm()) > 0]
    drawn = torch.stack([(handles[:, k] - handles[:, par[k]]).norm(dim=-1) / (rest[k] - rest[par[k]]).norm()
                         for k in bones], 1)  # (F, bones)
    metrics = {
        "frames": F_, "fps": fps, "bvh": str(cfg.motion.bvh), "bvh_fps": bvh.fps, "bvh_frames": bvh.num_frames,
        "up": up_name, "scale_pixels_per_unit": float(scale),
        "mapping": {n: mapping.joints.get(n) for n in names},
        "mapping_table": mapping.describe(),
        "planes": dict(zip(names, proj.planes)),
        "bone_length_ratio": {"min": float(drawn.min()), "max": float(drawn.max()),
                              "per_bone_min": {names[k]: float(drawn[:, i].min()) for i, k in enumerate(bones)},
                              "per_bone_max": {names[k]: float(drawn[:, i].max()) for i, k in enumerate(bones)}},
        "held_directions_frames": {names[k]: int(proj.held[:, k].sum()) for k in range(len(names))
                                   if bool(proj.held[:, k].any())},
        "ground_lift_max_px": float(proj.lift.max()),
        "flipped_triangles_per_frame": out["arap"]["flipped_triangles"],
        **out,
        "timings": {**timings, "solve_fps": F_ / timings["solve_s"] if timings.get("solve_s") else None,
                    "render_fps": F_ / timings["render_s"] if timings.get("render_s") else None},
    }
    write_json(out_dir / "metrics.json", metrics)
    return {"frames": F_, "fps": round(fps, 3), "character joints": len(names),
            "mapped": sum(s >= 0 for s in source), "flipped triangles (max)": out["arap"]["flipped_triangles_max"],
            "animation": "animation.gif, side_by_side.gif"}
