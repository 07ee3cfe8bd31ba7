"""Refining a finished ``task: cartoon`` run: corrected key-points at a few frames, propagated to
their neighbours (issue 6, item 5), and the retargeted frames re-rendered from them.

``torchretarget refine RUN --key FRAME:NAME=X,Y`` lands here for cartoon runs. The earlier run
is only read; the result is a new run folder with the same outputs (capture.json, masks/,
overlay.gif and, with a target, the retargeting outputs) and a ``refinement`` record in
metrics.json. The capture's masks and contours are recomputed from the source frames named in
the run's resolved config (deterministic), so the source files must still be there.
"""
from __future__ import annotations

import json
import pathlib
import time
from typing import Tuple

import torch

from ..core.errors import InputError
from ..core.keyframes import as_mapping, check_edits, frame_index, key_texts, parse_keys
from ..io.files import write_json, write_text

def _check_inside(corrections, masks, contours, names) -> None:
    """Refuse corrected positions off their frame's silhouette by more than 2 % of its diagonal (as
    ``run`` refuses such first-frame key-points): the capture cannot carry a point off the character."""
    from ..contour.geometry import distance_to_silhouette
    from ..track.keypoints import _EDGE_FRACTION

    for f, points in sorted(corrections.items()):
        if not 0 <= f < masks.shape[0]:
            continue  # refine_keypoints already refused it
        diag = float((contours[f].amax(0) - contours[f].amin(0)).norm())
        xy = torch.tensor([list(v) for v in points.values()], dtype=torch.float32)
        dist = distance_to_silhouette(masks[f:f + 1], xy[None])[0]
        far = [f"{n} at ({x:g}, {y:g}) is {float(d):.1f} px off" for (n, (x, y)), d in zip(points.items(), dist)
               if d > _EDGE_FRACTION * diag]
        if far:
            raise InputError(f"--key: corrections at frame {f} must lie on the character's silhouette (within "
                             f"{_EDGE_FRACTION * diag:.1f} px): {', '.join(far)}")


def refine_cartoon_run(run_dir, keys, out, progress: bool = False) -> Tuple[pathlib.Path, dict]:
    """Correct key-points of a cartoon run at some frames into a new run folder (the old one is kept).

    Args:
        run_dir: a finished ``task: cartoon`` run folder (its ``config.yaml`` is read by the typed loader).
        keys: ``["FRAME:NAME=X,Y", ...]``, ``{frame: {name: [x, y]}}`` or the
            :class:`~torchretarget.core.keyframes.KeyEdit` of a keys file; 0-based frames, source pixels.
        out: the new run folder (must not exist or be empty).
        progress: show progress bars (off by default; the CLI turns them on).

    Returns:
        ``(new_run_dir, summary)``.
    """
    from ..config import dump_config
    from ..io.animation import write_gif
    from ..io.images import write_masks
    from ..render.overlay import capture_overlay
    from ..track.refine import refine_keypoints
    from ..track.result import CaptureResult
    from . import run_context
    from .cartoon import capture_metrics, foreground_options, load_source
    from .refine import run_config

    start = time.perf_counter()
    run_dir = pathlib.Path(run_dir)
    key_edits = parse_keys(keys, "point")
    corrections = as_mapping(key_edits)
    info, cfg = run_config(run_dir)
    try:
        cap = json.loads((run_dir / "capture.json").read_text(encoding="utf-8"))
        metrics = json.loads((run_dir / "metrics.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(f"{run_dir}: not a complete cartoon run (capture.json, metrics.json readable): "
                         f"{exc}") from None
    names = list(cap["keypoint_names"])
    kps = torch.tensor(cap["keypoints"], dtype=torch.float32)
    conf = torch.tensor(cap["confidence"], dtype=torch.float32)

    def check(e, where):  # each edit named by where it was written (a --key, a keys file's line)
        frame_index(e.frame, where, kps.shape[0])
        if e.name not in names:
            raise InputError(f"{where}: the capture has no key-point named {e.name!r} (it has {', '.join(names)})")

    check_edits(key_edits, check)
    old = metrics.get("refinement", {})
    previous = [int(k) for k in old.get("keyframes", [])]
    res = refine_keypoints(kps, corrections, keypoint_names=names, confidence=conf,
                           previous_keyframes=previous, image_size=cap.get("image_size"))

    # the folder first: a non-empty --out is refused before any work
    with run_context(pathlib.Path(out), "refine", threads=cfg.run.threads, start=start) as ctx:
        path, log = ctx.path, ctx.log
        # The masks and contours of the capture, recomputed from the same source (cheap, deterministic).
        from ..contour.extract import outer_contours
        from ..image.foreground import foreground_masks
        images, frame_names, fps, _, _, truth = load_source(cfg.source)
        masks = foreground_masks(images, names=frame_names, **foreground_options(cfg.capture.foreground))
        contours = outer_contours(masks, n_points=cfg.capture.contour.n_points, names=frame_names,
                                  smooth_sigma=cfg.capture.contour.smooth_sigma)
        if len(frame_names) != kps.shape[0]:
            raise InputError(f"{run_dir}: capture.json has {kps.shape[0]} frames but its source now gives "
                             f"{len(frame_names)}; the source files changed since the run")
        _check_inside(corrections, masks, contours, names)
        refined = CaptureResult(keypoints=res.keypoints.float(), confidence=res.confidence.float(),
                                keypoint_names=names, frames=list(cap["frames"]), contours=contours, masks=masks,
                                matches=torch.full((max(0, len(frame_names) - 1), contours.shape[1]), -1),
                                match_cost=torch.zeros(max(0, len(frame_names) - 1)), failed=[])
        record = {"from": str(run_dir.resolve()), "keys": key_texts(corrections),
                  "keyframes": res.keyframes, "recomputed": res.recomputed,
                  "max_change_px": float((res.keypoints.float() - kps).norm(dim=-1).max())}
        out_fps = cfg.output.overlay_fps or fps
        log.info("refining %s: %s", run_dir, ", ".join(record["keys"]))
        write_text(path / "config.yaml", dump_config(cfg))
        write_json(path / "capture.json", {**cap, "keypoints": refined.keypoints, "confidence": refined.confidence})
        if cfg.output.masks:
            write_masks(path / "masks", masks, [f"{n.rsplit('.', 1)[0]}.png" for n in refined.frames])
        if cfg.output.overlay:
            write_gif(path / "overlay.gif", capture_overlay(images, contours, refined.keypoints,
                                                            refined.confidence, None,
                                                            cfg.capture.tracking.min_confidence, truth), out_fps,
                      workers=cfg.run.threads or None)
        new_metrics = {"capture": capture_metrics(refined, truth)}
        if cfg.target is not None:
            from .cartoon_retarget import retarget_capture
            new_metrics["retarget"] = retarget_capture(cfg.target, refined, images, path, log, out_fps,
                                                       progress=progress, gif_workers=cfg.run.threads or None)
        record["seconds"] = time.perf_counter() - start
        new_metrics["refinement"] = record
        write_json(path / "metrics.json", new_metrics)
        summary = {"refined from": str(run_dir), "corrections": ", ".join(record["keys"]),
                   "keyframes": res.keyframes, "recomputed frames": len(res.recomputed)}
        ctx.finish(task="cartoon", name=cfg.name, refined_from=str(run_dir.resolve()), summary=summary)
    return pathlib.Path(out), summary
