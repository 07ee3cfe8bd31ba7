"""``task: rig_recovery``: a rigged glTF model and desired meshes in, the rig's parameters per frame out.

Writes into the run folder:

* ``rig_params.json``: ``names`` (P), ``values`` (F x P), ``fps``, ``units``, ``solved`` (names);
* ``recovered.npz``: ``vertices`` (F x V x 3, the rig's meshes for the recovered parameters),
  ``desired`` (F x V x 3), ``faces`` (T x 3), ``params`` (F x P);
* ``retargeted.glb``: the model with the recovered animation added (``output.animation_name``);
* ``metrics.json``: vertex error relative to the bounding-box diagonal, bone-length error,
  parameter jitter, iterations, timings;
* ``param_curves.png``: the parameter curves (dashed: the source animation's own parameters when the
  desired meshes come from the model's own animation).
"""
from __future__ import annotations

import logging
import pathlib
import warnings

import torch

from ..core.errors import ConfigError, InputError, RetargetWarning
from ..io.files import write_json, write_npz
from ..recover import first_frame_params, recover_rig_params, solve_first_frame
from ..rig import load_rig, save_animation


def _same_file(a: pathlib.Path, b: pathlib.Path) -> bool:
    try:
        return a.resolve() == b.resolve()
    except OSError:
        return False


def _desired(cfg, rig, model_path: pathlib.Path, log):
    """``(vertices (F, V, 3), faces, frame indices, source params or None)``."""
    d = cfg.desired
    sel = slice(d.start, d.stop, d.step)
    if d.meshes is not None:
        from ..io.mesh import load_mesh_sequence, resolve_mesh_paths
        spec = d.meshes
        paths = resolve_mesh_paths(spec if isinstance(spec, (str, pathlib.Path)) else list(spec))
        chosen = paths[sel]
        if not chosen:
            raise InputError(f"desired.meshes: start={d.start}, stop={d.stop}, step={d.step} select no mesh out of "
                             f"{len(paths)}")
        verts, faces = load_mesh_sequence(chosen)
        if verts.shape[1] != rig.n_vertices:
            raise InputError(f"{chosen[0]}: expected {rig.n_vertices} vertices in the rig's order (the model "
                             f"{model_path.name} has {rig.n_vertices}), got {verts.shape[1]}")
        log.info("desired: %d meshes from %s", len(chosen), chosen[0].parent)
        return verts.to(rig.dtype), faces, list(range(len(paths)))[sel], None
    src_path = model_path if d.animation_file is None else d.animation_file
    own = _same_file(src_path, model_path)
    src_rig = rig if own else load_rig(src_path)
    if src_rig.n_vertices != rig.n_vertices:
        raise InputError(f"{src_path}: its meshes have {src_rig.n_vertices} vertices, the model {model_path.name} "
                         f"has {rig.n_vertices}; desired meshes must be in the model's vertex order")
    with torch.no_grad():
        exact, pose = src_rig.pose_from_animation(d.animation, fps=d.fps)
    frames = list(range(len(pose.times)))[sel]
    if not frames:
        raise InputError(f"desired: start={d.start}, stop={d.stop}, step={d.step} select no frame out of "
                         f"{len(pose.times)} of animation {d.animation or 0!r}")
    truth = None
    if own:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RetargetWarning)
            truth = rig.params_from_animation(d.animation, fps=d.fps)[frames]
        for w in caught:
            log.info("source animation: %s", w.message)
    log.info("desired: %d frames of animation %r of %s at %g fps", len(frames), d.animation or 0, src_path.name,
             d.fps)
    return exact.vertices[frames].to(rig.dtype), rig.faces, frames, truth


def _first_params(cfg, rig, desired, truth, log):
    src = cfg.first_frame.source
    if src == "animation" and truth is None:
        raise ConfigError("first_frame.source: 'animation' needs desired meshes from the model's own glTF animation "
                          "(desired.meshes null and desired.animation_file null or the model)")
    if src == "auto":
        src = "animation" if (truth is not None and cfg.model.controllers is None) else "solve"
    first = first_frame_params(rig, dict(cfg.first_frame.values), start=truth[0] if src == "animation" else None,
                               where="first_frame.values")
    if src == "solve":  # recover frame 0 from the rest parameters (the temporal term pulls towards them)
        r = cfg.recovery
        # the section's solver options as they are (a first-frame solve is one frame: no clip mode)
        res = solve_first_frame(rig, first, desired[:1],
                                **{k: v for k, v in r.solver_kwargs().items() if k != "mode"})
        first = res.params[1]
        log.info("first frame solved from the rest pose: %d iterations, max vertex error %.4g of the diagonal",
                 int(res.iterations[1]), float(res.relative_error[1]))
    log.info("first frame parameters: %s", src)
    return first, src


def run(cfg, out_dir: pathlib.Path, log: logging.Logger) -> dict:
    """Run the task into ``out_dir`` (a fresh folder); returns the summary the CLI prints."""
    out_dir = pathlib.Path(out_dir)
    model_path = cfg.model.path
    if model_path is None:
        from ..synthetic.rig import rigged_cylinder_glb
        model_path = rigged_cylinder_glb(out_dir / "model.glb", seed=cfg.run.seed)
        log.info("model: the synthetic rigged cylinder (model.glb)")
    rig = load_rig(model_path, cfg.model.controllers)
    log.info("rig: %d parameters, %d vertices, %d joints (%s)", rig.n_params, rig.n_vertices, rig.n_joints,
             cfg.model.controllers or "default rig")
    desired, faces, frames, truth = _desired(cfg, rig, pathlib.Path(model_path), log)
    first, first_src = _first_params(cfg, rig, desired, truth, log)
    r = cfg.recovery
    res = recover_rig_params(rig, desired, first, **r.solver_kwargs(), threads=cfg.run.threads or 1,
                             progress=cfg.run.progress)
    n_frames = desired.shape[0]
    log.info("recovered %d frames in %.2f s (%.1f frames/s)", n_frames, res.seconds,
             (n_frames - 1) / max(res.seconds, 1e-9))
    fps = cfg.desired.fps / cfg.desired.step
    with torch.no_grad():
        out = torch.cat([rig.forward(res.params[i:i + 64]).vertices for i in range(0, n_frames, 64)])
        joints = torch.cat([rig.forward(res.params[i:i + 64]).joints for i in range(0, n_frames, 64)])

    names = rig.param_names
    write_json(out_dir / "rig_params.json", {"names": names, "values": res.params, "fps": fps,
                                             "units": rig.param_units, "solved": [names[i] for i in res.solved],
                                             "frames": frames})
    write_npz(out_dir / "recovered.npz", vertices=out.float(), desired=desired.float(), faces=faces,
              params=res.params.float())
    if cfg.output.glb:
        save_animation(rig, out_dir / "retargeted.glb", res.params, fps=fps, name=cfg.output.animation_name)

    # metrics
    diag = rig.diagonal
    err = (out - desired).norm(dim=-1)
    pairs = rig.bone_pairs
    bone = {}
    if len(pairs):
        lengths = (joints[:, pairs[:, 1]] - joints[:, pairs[:, 0]]).norm(dim=-1)
        rel = (lengths - lengths[:1]).abs() / lengths[:1].clamp_min(1e-12 * diag)
        bone = {"max_relative": float(rel.max()), "mean_relative": float(rel.mean())}
    scale = rig.param_scale
    jitter = {}
    if n_frames >= 3:
        acc = (res.params[2:] - 2 * res.params[1:-1] + res.params[:-2]).abs() / scale
        jitter = {"mean_second_difference": float(acc.mean()), "max_second_difference": float(acc.max()),
                  "unit": "parameter units (radians, weights; lengths in 1 % of the diagonal) per frame^2"}
        if truth is not None:
            acc_t = (truth[2:] - 2 * truth[1:-1] + truth[:-2]).abs() / scale
            jitter["source_mean_second_difference"] = float(acc_t.mean())
    metrics = {
        "frames": n_frames, "parameters": rig.n_params, "solved": len(res.solved), "vertices": rig.n_vertices,
        "diagonal": diag, "first_frame": first_src,
        "vertex_error": {"max_relative": float(err.max() / diag), "mean_relative": float(err.mean() / diag),
                         "per_frame_max_relative": (err.max(-1).values / diag).tolist()},
        "bone_length_error": bone,
        "param_jitter": jitter,
        "iterations": {"mean": float(res.iterations[1:].float().mean()) if n_frames > 1 else 0.0,
                       "max": int(res.iterations.max()), "per_frame": res.iterations.tolist()},
        "evaluations": int(res.evaluations.sum()),
        "seconds": res.seconds,
        "frames_per_second": (n_frames - 1) / max(res.seconds, 1e-9),
        "weights": {"wu": r.wu, "ws": r.ws},
    }
    if truth is not None:
        metrics["source_param_error"] = {"max_abs": float((res.params - truth).abs().max()),
                                         "note": "against the source animation's own parameters (one solution "
                                                 "among possibly several)"}
    write_json(out_dir / "metrics.json", metrics)
    if cfg.output.curves:
        from ..render.curves import plot_param_curves
        moving = (res.params.max(0).values - res.params.min(0).values) / scale
        if truth is not None:
            moving = torch.maximum(moving, (truth.max(0).values - truth.min(0).values) / scale)
        keep = torch.argsort(moving, descending=True)[:cfg.output.max_curves].sort().values
        plot_param_curves(out_dir / "param_curves.png", [names[i] for i in keep], res.params[:, keep], fps,
                          before=None if truth is None else truth[:, keep], keyframes=[0],
                          title=f"{cfg.name}: recovered rig parameters" + (" (dashed: source)" if truth is not None
                                                                           else ""))
    return {"frames": n_frames, "parameters": f"{len(res.solved)} solved of {rig.n_params}",
            "max vertex error": f"{metrics['vertex_error']['max_relative'] * 100:.3f} % of the diagonal",
            "frames/s": round(metrics["frames_per_second"], 1)}
