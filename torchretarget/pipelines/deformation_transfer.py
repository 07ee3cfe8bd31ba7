"""``task: deformation_transfer``: source OBJ poses onto a target OBJ mesh, into a run folder.

Writes ``poses/frame_NNNN.obj`` (the target's poses), ``transfer.npz`` (``desired`` F x Vt x 3,
``faces``, ``pairs``, ``orphans``), ``metrics.json`` (fit residuals, edge-length distortion per
component, jitter, timings, warnings) and ``side_by_side.gif`` (source | target, shaded).
"""
from __future__ import annotations

import dataclasses
import logging
import pathlib
import time
import warnings

import numpy as np
import torch

from ..core.errors import InputError, RetargetWarning, warn
from ..io.files import write_json, write_npz
from ..io.mesh import load_mesh, load_mesh_sequence, resolve_mesh_paths, write_obj
from ..transfer import DeformationTransfer, TransferWeights, correspond, load_markers, validate_markers
from ..transfer.deformation_transfer import edge_length_distortion, jitter, temporal_weight
from ..transfer.gradients import frames_np


def _source_paths(cfg) -> list:
    spec = cfg.source.poses
    paths = resolve_mesh_paths(spec if isinstance(spec, (str, pathlib.Path)) else list(spec))
    sel = paths[cfg.source.start:cfg.source.stop:cfg.source.step]
    if not sel:
        raise InputError(f"source.poses: start={cfg.source.start}, stop={cfg.source.stop}, step={cfg.source.step} "
                         f"select no pose out of {len(paths)}")
    return sel


def fit_residuals(dt: DeformationTransfer, source_poses: torch.Tensor, target_poses: torch.Tensor) -> list:
    """Per frame, the mean Frobenius distance between paired target and source gradients (E1's residual)."""
    pairs = dt._pairs  # the pairs the solve used (none on degenerate triangles)
    tf = dt.target_faces.numpy()[pairs[:, 1]]
    t_inv = np.linalg.inv(frames_np(dt.target_reference.numpy(), tf))
    out = []
    for f in range(source_poses.shape[0]):
        s = dt._source_gradients_np(source_poses[f].double().numpy())[pairs[:, 0]]
        t = frames_np(target_poses[f].double().numpy(), tf) @ t_inv
        out.append(float(np.linalg.norm(t - s, axis=(-2, -1)).mean()))
    return out


def run(cfg, out_dir: pathlib.Path, log: logging.Logger) -> dict:
    """Run the task into ``out_dir`` (a fresh folder); returns the summary the CLI prints."""
    progress = cfg.run.progress
    out_dir = pathlib.Path(out_dir)
    src_ref, src_faces = load_mesh(cfg.source.reference)
    paths = _source_paths(cfg)
    poses, pose_faces = load_mesh_sequence(paths)
    if poses.shape[1] != src_ref.shape[0] or not torch.equal(pose_faces, src_faces):
        raise InputError(f"{paths[0]}: expected the vertex count and faces of source.reference "
                         f"({cfg.source.reference.name}, {src_ref.shape[0]} vertices), got {poses.shape[1]} vertices"
                         + ("" if poses.shape[1] != src_ref.shape[0] else " with other faces"))
    tgt_ref, tgt_faces = load_mesh(cfg.target.reference)
    first = None
    if cfg.target.first_frame is not None:
        first, ff = load_mesh(cfg.target.first_frame)
        if first.shape != tgt_ref.shape:
            raise InputError(f"{cfg.target.first_frame}: expected {tgt_ref.shape[0]} vertices like target.reference, "
                             f"got {first.shape[0]}")
    m_source = str(cfg.markers.file) if cfg.markers.file is not None else "markers.pairs"
    markers = load_markers(cfg.markers.file) if cfg.markers.file is not None else load_markers(cfg.markers.pairs)
    markers = validate_markers(markers, src_ref.shape[0], tgt_ref.shape[0], source=m_source)
    log.info("source %s: %d vertices, %d poses; target %s: %d vertices; %d markers", cfg.source.reference.name,
             src_ref.shape[0], poses.shape[0], cfg.target.reference.name, tgt_ref.shape[0], markers.shape[0])

    caught = []
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always", RetargetWarning)
        t0 = time.perf_counter()
        # the correspondence section's fields are correspond's keywords (tests/config/test_options.py)
        corr = correspond(src_ref, src_faces, tgt_ref, tgt_faces, markers, **dataclasses.asdict(cfg.correspondence),
                          weld_tolerance=cfg.solve.weld_tolerance, marker_source=m_source, progress=progress)
        t_corr = time.perf_counter() - t0
        log.info("correspondence in %.2f s: %s", t_corr, corr.summary())
        w = cfg.weights
        t0 = time.perf_counter()
        dt = DeformationTransfer(src_ref, src_faces, tgt_ref, tgt_faces, corr,
                                 TransferWeights(w.w1, w.w2, w.w3, w.w4, temporal_weight(w.w5, cfg.source.sequence)),
                                 weld_tolerance=cfg.solve.weld_tolerance, proximity=cfg.solve.proximity)
        t_build = time.perf_counter() - t0
        t0 = time.perf_counter()
        desired = dt.transfer(poses, initial=first, progress=progress, two_sided=w.two_sided)
        t_transfer = time.perf_counter() - t0
    for wrn in record:
        caught.append(str(wrn.message))
        log.warning("%s", wrn.message)
        warn(wrn.message)  # the CLI prints them too
    log.info("transfer: build %.2f s, %d frames in %.2f s (%s)", t_build, poses.shape[0], t_transfer, dt.stats)

    if cfg.output.poses:
        for i in range(desired.shape[0]):
            write_obj(out_dir / "poses" / f"frame_{i:04d}.obj", desired[i], tgt_faces)
    write_npz(out_dir / "transfer.npz", desired=desired.numpy().astype(np.float32), faces=tgt_faces.numpy(),
              pairs=corr.pairs.numpy(), orphans=corr.orphans.numpy(),
              source_files=np.array([p.name for p in paths]))
    diag = float((tgt_ref.max(0).values - tgt_ref.min(0).values).norm())
    residuals = fit_residuals(dt, poses.double(), desired)
    metrics = {
        "frames": int(desired.shape[0]),
        "source_files": [p.name for p in paths],
        "correspondence": corr.summary(),
        "solve": dt.stats,
        "weights": {**dt.weights.__dict__, "w5_given": cfg.weights.w5, "sequence": cfg.source.sequence,
                    "two_sided": cfg.weights.two_sided},  # w5 as used (null resolves by source.sequence)
        "fit_residual_per_frame": residuals,
        "fit_residual_mean": float(np.mean(residuals)),
        "edge_length_distortion": {"target": edge_length_distortion(tgt_ref, desired, tgt_faces),
                                   "source": edge_length_distortion(src_ref, poses, src_faces)},
        "jitter": {"target": jitter(desired), "source": jitter(poses),
                   "target_relative_to_diagonal": jitter(desired) / diag},
        "seconds": {"correspondence": t_corr, "factor_setup": t_build, "transfer": t_transfer,
                    "per_frame": t_transfer / desired.shape[0]},
        "warnings": caught,
    }
    write_json(out_dir / "metrics.json", metrics)
    if cfg.output.gif:
        from ..io.animation import write_gif
        from ..render.mesh3d import render_meshes, side_by_side
        size = (cfg.output.gif_size, cfg.output.gif_size)
        a = render_meshes(poses, src_faces, size=size, view=cfg.output.view, color=(0.85, 0.6, 0.45),
                          progress=progress)
        b = render_meshes(desired, tgt_faces, size=size, view=cfg.output.view, progress=progress)
        write_gif(out_dir / "side_by_side.gif", side_by_side(a, b), fps=cfg.output.fps,
                  workers=cfg.run.threads or None)
    return {"frames": int(desired.shape[0]), "target_vertices": int(tgt_ref.shape[0]),
            "pairs": int(corr.pairs.shape[0]), "orphans": int(corr.orphans.numel()),
            "fit_residual_mean": round(float(np.mean(residuals)), 6),
            "seconds_per_frame": round(t_transfer / desired.shape[0], 4)}
