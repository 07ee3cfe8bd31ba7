"""``task: cartoon``: capture key-points from a clip and, with a ``target`` section, retarget them.

Writes ``capture.json``, ``masks/``, ``overlay.gif`` and ``metrics.json`` (and, with a target, the
retargeting outputs of :mod:`torchretarget.pipelines.cartoon_retarget`).
"""
from __future__ import annotations

import sys
import time
from typing import Dict, Optional

import torch

from ..core.errors import ConfigError
from ..io.files import write_json

_MATCH_FIELDS = {
    "shape_context": ("n_radial", "n_angular", "r_inner", "r_outer", "rotation_invariant"),
    "matching": ("method", "outlier_cost", "locality", "sinkhorn_epsilon", "sinkhorn_iterations", "backend"),
}


def match_options(capture) -> Dict:
    """The ``capture`` config's matching settings as keyword arguments of ``match_shapes``."""
    opts = {k: getattr(capture.shape_context, k) for k in _MATCH_FIELDS["shape_context"]}
    opts.update({k: getattr(capture.matching, k) for k in _MATCH_FIELDS["matching"]})
    opts["regularization"] = tuple(capture.tps.regularization[: capture.tps.iterations]) + \
        (capture.tps.regularization[-1],) * max(0, capture.tps.iterations - len(capture.tps.regularization))
    return opts


def foreground_options(fg) -> Dict:
    from ..io.images import load_image
    return dict(method=fg.method, background=load_image(fg.background) if fg.background is not None else None,
                color_key=fg.color_key, threshold=fg.threshold, alpha_threshold=fg.alpha_threshold, blur_sigma=fg.blur_sigma,
                open_radius=fg.open_radius, close_radius=fg.close_radius, fill_holes=fg.fill_holes,
                blob_ambiguity=fg.blob_ambiguity)


def load_source(source):
    """Frames, names, fps, key-points (K, 2), key-point names and optional ground truth of ``source``."""
    truth = None
    if source.frames is None:
        from ..synthetic.cartoon import synthetic_cartoon
        s = source.synthetic
        clip = synthetic_cartoon(n_frames=s.n_frames, width=s.width, height=s.height, motion=s.motion, seed=s.seed)
        images = clip.images[source.start:source.stop:source.step]
        truth = clip.joints[source.start:source.stop:source.step]
        names = [f"frame_{i:04d}" for i in range(source.start, source.start + len(images) * source.step, source.step)]
        fps = source.fps or clip.fps
        if source.keypoints:
            unknown = [k for k in source.keypoints if k not in clip.joint_names]
            kp_names = list(source.keypoints)
            kps = torch.tensor([source.keypoints[k] for k in kp_names], dtype=torch.float32)
            truth = None if unknown else truth[:, [clip.joint_names.index(k) for k in kp_names]]
        else:
            kp_names, kps = list(clip.joint_names), truth[0].clone()
    else:
        from ..io.frames import load_frames
        clip = load_frames(source.frames, start=source.start, stop=source.stop, step=source.step)
        images, names = clip.images, clip.names
        fps = source.fps or clip.fps or 12.0
        if not source.keypoints:
            raise ConfigError("source.keypoints: required when source.frames is given (name: [x, y] on frame 0)")
        kp_names = list(source.keypoints)
        kps = torch.tensor([source.keypoints[k] for k in kp_names], dtype=torch.float32)
    if source.skeleton:  # checked before the clip is tracked
        from ..track.keypoints import check_parents
        check_parents(source.skeleton, kp_names, where="source.skeleton")
    return images, names, float(fps), kps, kp_names, truth


def capture(cfg, log=None, progress: Optional[bool] = None):
    """Run the capture stages of a cartoon config; returns ``(result, images, fps, truth, timings)``."""
    from ..contour.extract import outer_contours
    from ..image.foreground import foreground_masks
    from ..track.keypoints import track_contours

    progress = cfg.run.progress if progress is None else progress
    timings = {}
    t0 = time.perf_counter()
    images, names, fps, kps, kp_names, truth = load_source(cfg.source)
    timings["load_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    masks = foreground_masks(images, names=names, **foreground_options(cfg.capture.foreground))
    timings["foreground_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    contours = outer_contours(masks, n_points=cfg.capture.contour.n_points, names=names,
                              smooth_sigma=cfg.capture.contour.smooth_sigma)
    timings["contours_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    tr = cfg.capture.tracking
    if cfg.capture.matching.method == "hungarian":
        from ..match import kernels

        if kernels.will_compile():  # say why the first run sits still
            note = "compiling the shape-matching kernels (first run only, about 20 s; cached afterwards)"
            if progress:
                print(note, file=sys.stderr)
            if log is not None:
                log.info(note)
    result = track_contours(contours, masks, kps, keypoint_names=kp_names, frame_names=names, anchor=tr.anchor,
                            anchor_weight=tr.anchor_weight, keep_inside=tr.keep_inside,
                            min_confidence=tr.min_confidence, progress=progress,
                            parents=dict(cfg.source.skeleton) or None, bone_tolerance=tr.bone_tolerance,
                            **match_options(cfg.capture))
    timings["tracking_s"] = time.perf_counter() - t0
    if log is not None:
        log.info("captured %d frames, %d key-points (%s)", len(names), len(kp_names),
                 ", ".join(f"{k} {v:.3f}s" for k, v in timings.items()))
    return result, images, fps, truth, timings


def capture_metrics(result, truth=None, timings=None) -> Dict:
    """Per-clip figures of a capture: confidence, match cost, failures, and error against ground truth."""
    conf = result.confidence
    diag = (result.contours[0].amax(0) - result.contours[0].amin(0)).norm()
    m = {
        "n_frames": int(conf.shape[0]), "n_keypoints": int(conf.shape[1]),
        "confidence_mean": float(conf.mean()), "confidence_min": float(conf.min()),
        "confidence_per_frame": conf.mean(1), "match_cost_per_pair": result.match_cost,
        "failed_frames": [result.frames[i] for i in result.failed],
        "silhouette_area_per_frame": result.masks.flatten(1).sum(1),
    }
    if truth is not None:
        err = (result.keypoints - truth).norm(dim=-1)  # (F, K)
        m["ground_truth"] = {
            "bbox_diagonal_px": float(diag),
            "mean_error_px": float(err.mean()), "max_error_px": float(err.max()),
            "mean_error_pct_of_diagonal": float(100 * err.mean() / diag),
            "mean_error_pct_per_frame": 100 * err.mean(1) / diag,
        }
    if timings:
        m["timings"] = timings
    return m


def run(cfg, out_dir, log) -> Dict:
    from ..io.animation import write_gif
    from ..io.images import write_masks
    from ..render.overlay import capture_overlay

    result, images, fps, truth, timings = capture(cfg, log)
    out_fps = cfg.output.overlay_fps or fps
    H, W = result.masks.shape[1:]
    write_json(out_dir / "capture.json", {
        "frames": result.frames, "keypoint_names": result.keypoint_names, "keypoints": result.keypoints,
        "confidence": result.confidence, "fps": fps, "image_size": [W, H],
        "convention": "pixels of the source frames, x right, y down",
        "failed_frames": [result.frames[i] for i in result.failed],
    })
    if cfg.output.masks:
        write_masks(out_dir / "masks", result.masks, [f"{n.rsplit('.', 1)[0]}.png" for n in result.frames])
    if cfg.output.overlay:
        overlay = capture_overlay(images, result.contours, result.keypoints, result.confidence, result.matches,
                                  cfg.capture.tracking.min_confidence, truth)
        write_gif(out_dir / "overlay.gif", overlay, out_fps, workers=cfg.run.threads or None)
    metrics = {"capture": capture_metrics(result, truth, timings)}
    summary = {"frames": len(result.frames), "keypoints": len(result.keypoint_names),
               "mean confidence": round(metrics["capture"]["confidence_mean"], 3)}
    if truth is not None:
        summary["mean error vs ground truth (% of bbox diagonal)"] = round(
            metrics["capture"]["ground_truth"]["mean_error_pct_of_diagonal"], 3)
    target = getattr(cfg, "target", None)
    if target is not None:
        from .cartoon_retarget import retarget_capture
        metrics["retarget"] = retarget_capture(target, result, images, out_dir, log, out_fps,
                                               progress=cfg.run.progress, gif_workers=cfg.run.threads or None)
        summary["animation"] = "animation.gif, side_by_side.gif"
    write_json(out_dir / "metrics.json", metrics)
    summary["overlay"] = "overlay.gif" if cfg.output.overlay else "off"
    return summary
