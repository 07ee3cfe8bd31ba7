"""Refining a finished run: keyframe edits applied to a run's rig parameters, into a NEW run folder.

Works on ``rig_recovery`` run folders (``rig_params.json`` + ``recovered.npz``) and ``rig_retarget``
ones (``rig_params.json`` + ``transfer.npz``). The earlier run is only read. The new folder (default:
the sibling ``RUNNAME-refined-N``) holds the same outputs as the original, refined:

* ``config.yaml`` (the original's, unchanged: the refinement is recorded in ``metrics.json``),
  ``model.glb`` when the original had one (the synthetic model), ``run.json``, ``run.log``;
* ``rig_params.json`` (``names``, ``values`` F x P, ``fps``...), ``recovered.npz`` or
  ``transfer.npz`` (same arrays; ``desired`` moved by the edits, ``vertices``/``recovered`` and
  ``params`` refined);
* ``retargeted.glb`` (the model with the refined animation), ``param_curves.png`` (all moving
  parameters, dashed: before), ``refined_curves.png`` (the edited parameters before and after,
  keyframes marked) and ``before_after.gif`` (the meshes before the edits | after);
* ``metrics.json``: the original's metrics plus a ``refinement`` record: ``from``, ``keys``, ``edits``,
  ``keyframes`` (all held frames, reused by the next refinement of this run), ``recomputed``,
  ``spans``, ``vertex_error`` after refinement, ``seconds``.

Refining a refined run keeps its keyframes: the earlier edits stay held exactly. The desired meshes
follow the edits in rig space by default (``propagate="rig"``); ``propagate="transfer"`` re-runs a
``rig_retarget`` run's motion transfer with E5/E6 (:mod:`torchretarget.transfer.refine`).
"""
from __future__ import annotations

import json
import pathlib
import re
import shutil
import time
from typing import Optional, Tuple

import numpy as np
import torch

from ..config.rig_retarget import RROutputSection, TransferOptions
from ..core.errors import InputError, warn
from ..core.keyframes import as_mapping, check_edits, key_texts, parse_keys
from ..io.files import write_json, write_npz
from ..io.run_folder import COMPLETE_MARKER, is_run_folder
from ..recover.refine import parse_keyframes, refine_rig_params

_RR_OUTPUT = RROutputSection()
_TASKS = {"rig_recovery": ("model", "recovered.npz", "vertices", "recovered"),
          "rig_retarget": ("target", "transfer.npz", "recovered", "retargeted")}


def default_refined_dir(run_dir: pathlib.Path) -> pathlib.Path:
    """The sibling ``RUNNAME-refined-N`` with the first free ``N`` (a refined run's suffix is replaced)."""
    base = re.sub(r"-refined-\d+$", "", run_dir.name)
    n = 1
    while (run_dir.parent / f"{base}-refined-{n}").exists():
        n += 1
    return run_dir.parent / f"{base}-refined-{n}"


def _read_json(path: pathlib.Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: missing; the run folder is incomplete") from None
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: cannot read it as JSON ({exc})") from None


def run_config(run_dir: pathlib.Path):
    """A finished run's ``(run.json record, config)``: its ``config.yaml`` by the typed loader, so the
    schema's defaults are the only defaults (relative paths resolve against the run folder).

    Raises:
        InputError: no such folder, not a finished run, an unreadable or invalid ``config.yaml``.
    """
    from ..config import config_from_data
    from ..config.loader import read_yaml

    if not run_dir.exists():
        raise InputError(f"{run_dir}: no such run folder")
    if not is_run_folder(run_dir):
        raise InputError(f"{run_dir}: not a run folder (expected a finished run with {COMPLETE_MARKER} and "
                         "config.yaml, as `torchretarget run` writes)")
    info = _read_json(run_dir / COMPLETE_MARKER)
    cfg = config_from_data(read_yaml(run_dir / "config.yaml"), run_dir.resolve(), source=str(run_dir / "config.yaml"))
    return (info if isinstance(info, dict) else {}), cfg


def _load_run(run_dir: pathlib.Path):
    """``(task, config, rig, params (F, P), fps, arrays dict, metrics, rig_params dict, run.json)`` of a run."""
    from ..rig import load_rig

    info, cfg = run_config(run_dir)
    task = info.get("task")
    if task not in _TASKS:
        raise InputError(f"{run_dir}: a {task!r} run; refine works on rig_recovery, rig_retarget and cartoon runs")
    section, npz_name, _, _ = _TASKS[task]
    model = getattr(cfg, section)
    path = model.path if model.path is not None else run_dir / "model.glb"  # rig_recovery's synthetic model
    if not path.is_file():
        raise InputError(f"{run_dir / 'config.yaml'}: {section}.path: model {path} does not exist")
    rig = load_rig(path, model.controllers)
    rp = _read_json(run_dir / "rig_params.json")
    try:
        names, values, fps = rp["names"], rp["values"], float(rp["fps"])
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{run_dir / 'rig_params.json'}: expected keys names, values, fps") from None
    if list(names) != list(rig.param_names):
        raise InputError(f"{run_dir / 'rig_params.json'}: names do not match the rig of {path.name} "
                         f"({len(names)} names, the rig has {rig.n_params} parameters)")
    params = torch.as_tensor(np.asarray(values, dtype=np.float64), dtype=rig.dtype)
    if params.dim() != 2 or params.shape[1] != rig.n_params:
        raise InputError(f"{run_dir / 'rig_params.json'}: values: expected shape Fx{rig.n_params}, "
                         f"got {tuple(params.shape)}")
    try:
        with np.load(run_dir / npz_name) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise InputError(f"{run_dir / npz_name}: cannot read it ({exc})") from None
    if "desired" not in arrays:
        raise InputError(f"{run_dir / npz_name}: expected an array 'desired' (the desired meshes)")
    metrics = _read_json(run_dir / "metrics.json") if (run_dir / "metrics.json").is_file() else {}
    return task, cfg, rig, params, fps, arrays, metrics, rp, info


def _refined_transfer(cfg, run_dir: pathlib.Path, arrays, rig, params, new_params, keyframes, previous, progress):
    """The desired meshes re-solved by motion transfer with E5/E6 (a ``rig_retarget`` run's own transfer)."""
    from ..transfer.refine import refine_transfer
    from .rig_retarget import build_transfer, load_source_animation

    s = cfg.source
    source = s.path if s.path is not None else (list(s.meshes) if isinstance(s.meshes, list) else s.meshes)
    src = load_source_animation(source, s.animation, s.fps, reference=s.reference, start=s.start, stop=s.stop,
                                step=s.step)
    if src.poses.shape[0] != params.shape[0]:
        raise InputError(f"{run_dir}: the source now gives {src.poses.shape[0]} frames, the run has "
                         f"{params.shape[0]} (has the source file changed?)")
    if "markers" not in arrays:
        raise InputError(f"{run_dir / 'transfer.npz'}: no 'markers' array; cannot rebuild the motion transfer")
    with torch.no_grad():
        target_ref = rig.forward(rig.default_params()).vertices[0].double()
    mt = build_transfer(src.reference, src.faces, target_ref, rig.faces, torch.as_tensor(arrays["markers"]).long(),
                        TransferOptions.from_config(cfg), marker_source="transfer.npz markers", progress=progress)
    frames = sorted(keyframes)
    with torch.no_grad():
        meshes = rig.forward(new_params[frames]).vertices
    return refine_transfer(mt.transfer, src.poses, torch.as_tensor(arrays["desired"]).double(),
                           {f: meshes[j] for j, f in enumerate(frames)}, previous_keyframes=previous,
                           progress=progress)


def refine_run(run_dir, keys, out=None, progress: bool = False, propagate: str = "rig"
               ) -> Tuple[pathlib.Path, dict]:
    """Refine a finished ``rig_recovery`` / ``rig_retarget`` run with keyframe edits, into a new run folder.

    The run's ``config.yaml`` is read by the typed loader: the refinement solves with the run's
    ``recovery`` weights and solver settings (``wu``, ``ws``, ``solve``, ``max_iter`` per span,
    ``tolerance``, ``history_size``) and ``run.threads``. Cartoon runs go to
    :func:`~torchretarget.pipelines.cartoon_refine.refine_cartoon_run`.

    Args:
        run_dir: the earlier run's folder (only read, never changed).
        keys: ``["FRAME:PARAM=VALUE", ...]``, ``{frame: {param: value}}`` or the
            :class:`~torchretarget.core.keyframes.KeyEdit` of :func:`~torchretarget.core.keyframes.keys_from_file`
            (0-based frames; values in the parameter's unit: radians, file units, weights). Values outside a
            parameter's bounds are refused.
        out: the new run folder (must not exist or be empty); default ``RUNNAME-refined-N`` beside ``run_dir``.
        progress: show progress bars (off by default; the CLI turns them on).
        propagate: how the desired meshes follow the edits: ``"rig"`` (moved by the rig's displacement
            of the alpha-blended edits, any run) or ``"transfer"`` (``rig_retarget`` runs only: the
            motion transfer is rebuilt from the run's config and markers and re-solved with E5/E6
            around the edited keyframes' meshes, thesis eq. 3.10; slower: the correspondence is
            computed again).

    Returns:
        ``(new_run_dir, summary)``.

    Raises:
        InputError: not a run folder, a task refine does not handle, a malformed key, an unknown parameter, a
            frame out of range, a value outside its bounds (naming the ``--key`` or the keys file and line).
            Nothing is written then.
        OutputError: ``out`` exists and is not empty.
    """
    from ..rig import save_animation
    from . import run_context

    start = time.perf_counter()
    run_dir = pathlib.Path(run_dir)
    info = _read_json(run_dir / COMPLETE_MARKER) if is_run_folder(run_dir) else None
    if isinstance(info, dict) and info.get("task") == "cartoon":  # key-point corrections (2D)
        from .cartoon_refine import refine_cartoon_run
        return refine_cartoon_run(run_dir, keys, pathlib.Path(out) if out is not None else default_refined_dir(run_dir),
                                  progress=progress)
    key_edits = parse_keys(keys, "param")
    edits_by_name = as_mapping(key_edits)
    if propagate not in ("rig", "transfer"):
        raise InputError(f"propagate: expected 'rig' or 'transfer', got {propagate!r}")
    task, cfg, rig, params, fps, arrays, metrics, rp, info = _load_run(run_dir)
    if propagate == "transfer" and task != "rig_retarget":
        raise InputError(f"{run_dir}: --propagate transfer needs a rig_retarget run (a motion transfer to re-run), "
                         f"this is a {task} run")
    n_frames = params.shape[0]
    # refuse bad edits before writing, each named by where it was written (a --key, a file's line)
    check_edits(key_edits, lambda e, where: parse_keyframes(rig, {e.frame: {e.name: e.value}}, n_frames, where=where))
    edits = parse_keyframes(rig, edits_by_name, n_frames, where="keys")
    desired = torch.as_tensor(arrays["desired"], dtype=rig.dtype)
    if tuple(desired.shape) != (n_frames, rig.n_vertices, 3):
        raise InputError(f"{run_dir / _TASKS[task][1]}: desired: expected shape {n_frames}x{rig.n_vertices}x3, got "
                         f"{tuple(desired.shape)}")
    old = metrics.get("refinement", {}) if isinstance(metrics, dict) else {}
    previous = [int(k) for k in old.get("keyframes", []) if 0 <= int(k) < n_frames]
    r = cfg.recovery
    out = pathlib.Path(out) if out is not None else default_refined_dir(run_dir)
    section, npz_name, verts_key, _ = _TASKS[task]
    names = list(rig.param_names)
    output = cfg.output
    # rig_recovery runs have no GIF settings: the before | after GIF takes rig_retarget's defaults
    gif_output = output if hasattr(output, "gif_size") else _RR_OUTPUT
    with run_context(out, "refine", threads=cfg.run.threads, start=start) as ctx:
        path, log = ctx.path, ctx.log
        if r.precondition != "gauss_newton":
            warn(f"recovery.precondition={r.precondition!r} of the run is not used by refine: its span "
                 "solves whiten by the Gauss-Newton matrix")
        transfer_info = None
        if propagate == "transfer":
            new_keys = params.clone()
            for f, vals in edits.items():
                for i, v in vals.items():
                    new_keys[f, i] = v
            tr = _refined_transfer(cfg, run_dir, arrays, rig, params, new_keys, list(edits), previous, progress)
            desired = tr.desired.to(rig.dtype)
            transfer_info = {"recomputed": tr.recomputed, "sweeps": tr.sweeps}
        res = refine_rig_params(rig, desired, params, edits_by_name, previous_keyframes=previous, wu=r.wu, ws=r.ws,
                                solve=r.solve or None, propagate=propagate == "rig", max_iter=r.max_iter,
                                tolerance=r.tolerance, history_size=r.history_size, threads=cfg.run.threads or 1,
                                progress=progress)
        with torch.no_grad():
            verts = torch.cat([rig.forward(res.params[i:i + 64]).vertices for i in range(0, n_frames, 64)])
        diag = rig.diagonal
        err = (verts - res.desired).norm(dim=-1)
        record = {
            "from": str(run_dir.resolve()),
            "keys": key_texts(edits_by_name),
            "edits": {str(f): e for f, e in sorted(edits_by_name.items())}, "edited": res.edited,
            "keyframes": res.keyframes, "recomputed": res.recomputed,
            "spans": [list(s) for s in res.spans], "iterations": res.iterations,
            "solver": {"max_iter": r.max_iter, "tolerance": r.tolerance, "precondition": "gauss_newton"},
            "vertex_error": {"max_relative": float(err.max() / diag), "mean_relative": float(err.mean() / diag),
                             "per_frame_max_relative": (err.max(-1).values / diag).tolist()},
            "max_param_change": float((res.params - params).abs().max()),
            "propagate": propagate, **({"transfer": transfer_info} if transfer_info else {}),
            "history": list(old.get("history", [])) + ([{k: old[k] for k in ("from", "keys") if k in old}] if old
                                                       else []),
        }
        log.info("refining %s (%s): %s", run_dir, task, ", ".join(record["keys"]))
        log.info("keyframes %s; recomputed %d frames in %d spans", res.keyframes, len(res.recomputed),
                 len(res.spans))
        shutil.copyfile(run_dir / "config.yaml", path / "config.yaml")
        if (run_dir / "model.glb").is_file():
            shutil.copyfile(run_dir / "model.glb", path / "model.glb")
        write_json(path / "rig_params.json", {**rp, "values": res.params})
        arrays = dict(arrays)
        before_verts = torch.as_tensor(arrays[verts_key])
        arrays["desired"] = res.desired.float()
        arrays[verts_key] = verts.float()
        if "params" in arrays:
            arrays["params"] = res.params.float()
        write_npz(path / npz_name, **arrays)
        if output.glb:
            save_animation(rig, path / "retargeted.glb", res.params, fps=fps, name=output.animation_name)
        from ..render.curves import plot_param_curves
        edited_cols = sorted({names.index(n) for e in edits_by_name.values() for n in e})
        plot_param_curves(path / "refined_curves.png", [names[i] for i in edited_cols],
                          res.params[:, edited_cols], fps, before=params[:, edited_cols],
                          keyframes=res.keyframes, title="refined parameters (dashed: before)")
        if output.curves:
            scale = rig.param_scale
            moving = torch.maximum(res.params.max(0).values - res.params.min(0).values,
                                   params.max(0).values - params.min(0).values) / scale
            keep = torch.argsort(moving, descending=True)[:output.max_curves].sort().values
            plot_param_curves(path / "param_curves.png", [names[i] for i in keep], res.params[:, keep], fps,
                              before=params[:, keep], keyframes=res.keyframes,
                              title="refined rig parameters (dashed: before refinement)")
        if getattr(output, "gif", True):  # rig_recovery runs have no output.gif: always written
            _before_after_gif(path / "before_after.gif", before_verts, verts,
                              arrays["faces"] if "faces" in arrays else rig.faces, gif_output, fps, progress,
                              cfg.run.threads or None)
        record["seconds"] = time.perf_counter() - start
        write_json(path / "metrics.json", {**(metrics if isinstance(metrics, dict) else {}), "refinement": record})
        summary = {"refined from": str(run_dir), "edits": ", ".join(record["keys"]),
                   "keyframes": res.keyframes,
                   "recomputed": f"{len(res.recomputed)} of {n_frames} frames ({_ranges(res.recomputed)})",
                   "max vertex error": f"{record['vertex_error']['max_relative'] * 100:.3f} % of the diagonal"}
        ctx.finish(task=task, name=info.get("name", task), refined_from=str(run_dir.resolve()), summary=summary)
    return out, summary


def _before_after_gif(path: pathlib.Path, before, after, faces, output, fps: float, progress: bool,
                      workers: Optional[int] = None) -> None:
    """``before_after.gif``: the run's meshes before the edits | after, shaded, one camera for both
    (``output``: the run's ``output`` section, its ``gif_size``, ``view`` and ``gif_fps``; ``workers``: the GIF
    writer's)."""
    from ..io.animation import write_gif
    from ..render.mesh3d import camera_bounds, render_meshes, side_by_side, view_rotation

    size, view = output.gif_size, output.view
    both = torch.cat([torch.as_tensor(before, dtype=torch.float64), torch.as_tensor(after, dtype=torch.float64)])
    bounds = camera_bounds(both.numpy() @ np.asarray(view_rotation(view)).T)
    faces = torch.as_tensor(faces)
    a = render_meshes(before, faces, size=(size, size), view=view, color=(0.7, 0.7, 0.7), bounds=bounds,
                      progress=progress)
    b = render_meshes(after, faces, size=(size, size), view=view, bounds=bounds, progress=progress)
    write_gif(path, side_by_side(a, b), fps=output.gif_fps or fps, workers=workers)


def _ranges(frames) -> str:
    """``[2, 3, 4, 7, 8]`` -> ``"2-4, 7-8"``."""
    parts, run = [], []
    for f in frames:
        if run and f == run[-1] + 1:
            run.append(f)
        else:
            if run:
                parts.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
            run = [f]
    if run:
        parts.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
    return ", ".join(parts) or "none"
