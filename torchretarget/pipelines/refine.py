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
from typing import Dict, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import torch
import yaml

from ..core.errors import InputError
from ..io.files import write_json, write_npz
from ..io.run_folder import COMPLETE_MARKER, RunFolder, is_run_folder
from ..recover.refine import parse_keyframes, refine_rig_params

_TASKS = {"rig_recovery": ("model", "recovered.npz", "vertices", "recovered"),
          "rig_retarget": ("target", "transfer.npz", "recovered", "retargeted")}
_KEY = re.compile(r"^\s*(-?\d+)\s*:\s*([^=]+?)\s*=\s*(\S+)\s*$")


def parse_keys(keys: Union[Sequence[str], Mapping]) -> Dict[int, Dict[str, float]]:
    """``["6:Middle.rz=0.4", ...]`` (or an already parsed mapping) to ``{6: {"Middle.rz": 0.4}}``.

    Raises:
        InputError: a string not of the form ``FRAME:PARAM=VALUE`` (naming it), no key at all.
    """
    if isinstance(keys, Mapping):
        out = {}
        for frame, edits in keys.items():
            try:
                f = int(frame)
            except (TypeError, ValueError):
                raise InputError(f"keys: frame {frame!r} is not an integer frame index") from None
            out[f] = dict(edits) if isinstance(edits, Mapping) else edits
        if not out:
            raise InputError("keys: expected at least one edit FRAME:PARAM=VALUE, got none")
        return out
    if isinstance(keys, str):
        keys = [keys]
    out: Dict[int, Dict[str, float]] = {}
    for key in keys:
        m = _KEY.match(str(key))
        if m is None:
            raise InputError(f"--key {key!r}: expected FRAME:PARAM=VALUE, e.g. 6:LowerLeg.L.rx=0.4")
        try:
            value = float(m.group(3))
        except ValueError:
            raise InputError(f"--key {key!r}: value {m.group(3)!r} is not a number") from None
        out.setdefault(int(m.group(1)), {})[m.group(2)] = value
    if not out:
        raise InputError("keys: expected at least one edit FRAME:PARAM=VALUE, got none")
    return out


def keys_from_file(path) -> list:
    """The edits of a YAML file as ``--key`` strings, so one parser checks both.

    The file maps frames (0-based) to ``{name: value}``: a number for a rig parameter, ``[x, y]``
    (pixels) for a cartoon key-point::

        6: {LowerLeg.L.rx: 0.4, Middle.rz: -0.2}
        12: {l_hand: [140, 120]}

    Raises:
        InputError: the file is missing or unreadable, is not such a mapping, or holds another kind
            of value (naming the file, frame and name).
    """
    import yaml

    path = pathlib.Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: no such keys file") from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise InputError(f"{path}: cannot read the keys file: {exc}") from None
    if not isinstance(data, Mapping) or not data:
        raise InputError(f"{path}: expected a mapping FRAME: {{NAME: VALUE}}, got {type(data).__name__}")

    def number(v) -> bool:
        return isinstance(v, (int, float)) and not isinstance(v, bool)

    keys = []
    for frame, edits in data.items():
        if isinstance(frame, bool) or not isinstance(frame, int):
            raise InputError(f"{path}: frame {frame!r}: expected a 0-based frame number")
        if not isinstance(edits, Mapping) or not edits:
            raise InputError(f"{path}: frame {frame}: expected a mapping {{NAME: VALUE}}, got {edits!r}")
        for name, value in edits.items():
            if number(value):
                keys.append(f"{frame}:{name}={value!r}")
            elif isinstance(value, (list, tuple)) and len(value) == 2 and all(number(v) for v in value):
                keys.append(f"{frame}:{name}={value[0]!r},{value[1]!r}")
            else:
                raise InputError(f"{path}: frame {frame}, {name}: expected a number (rig parameter) or "
                                 f"[x, y] (key-point), got {value!r}")
    return keys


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


def _resolve(spec, run_dir: pathlib.Path) -> Optional[pathlib.Path]:
    if spec is None:
        return None
    p = pathlib.Path(spec)
    if not p.is_absolute() and not p.exists() and (run_dir / p).exists():
        p = run_dir / p
    return p


def _load_run(run_dir: pathlib.Path):
    """``(task, config dict, rig, params (F, P), fps, arrays dict, metrics, rig_params dict)`` of a run."""
    from ..rig import load_rig

    if not run_dir.exists():
        raise InputError(f"{run_dir}: no such run folder")
    if not is_run_folder(run_dir):
        raise InputError(f"{run_dir}: not a run folder (expected a finished run with {COMPLETE_MARKER} and "
                         "config.yaml, as `torchretarget run` writes)")
    info = _read_json(run_dir / COMPLETE_MARKER)
    task = info.get("task") if isinstance(info, dict) else None
    if task not in _TASKS:
        raise InputError(f"{run_dir}: a {task!r} run; refine works on rig_recovery and rig_retarget runs "
                         "(2D captures: torchretarget.track.refine)")
    try:
        cfg = yaml.safe_load((run_dir / "config.yaml").read_text(encoding="utf-8")) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise InputError(f"{run_dir / 'config.yaml'}: cannot read it ({exc})") from None
    section, npz_name, _, _ = _TASKS[task]
    model = cfg.get(section) or {}
    path = _resolve(model.get("path"), run_dir)
    if path is None:  # rig_recovery's synthetic model, written into the run folder
        path = run_dir / "model.glb"
    if not path.is_file():
        raise InputError(f"{run_dir / 'config.yaml'}: {section}.path: model {path} does not exist")
    rig = load_rig(path, _resolve(model.get("controllers"), run_dir))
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
    from ..transfer import TransferWeights
    from ..transfer.refine import refine_transfer
    from .rig_retarget import build_transfer, load_source_animation

    s = cfg.get("source") or {}
    if s.get("path") is not None:
        source = _resolve(s["path"], run_dir)
    else:
        meshes = s.get("meshes")
        source = [_resolve(m, run_dir) for m in meshes] if isinstance(meshes, list) else _resolve(meshes, run_dir)
    src = load_source_animation(source, s.get("animation"), float(s.get("fps", 30.0)),
                                reference=_resolve(s.get("reference"), run_dir), start=int(s.get("start", 0)),
                                stop=s.get("stop"), step=int(s.get("step", 1)))
    if src.poses.shape[0] != params.shape[0]:
        raise InputError(f"{run_dir}: the source now gives {src.poses.shape[0]} frames, the run has "
                         f"{params.shape[0]} (has the source file changed?)")
    if "markers" not in arrays:
        raise InputError(f"{run_dir / 'transfer.npz'}: no 'markers' array; cannot rebuild the motion transfer")
    w = cfg.get("weights") or {}
    c = dict(cfg.get("correspondence") or {})
    solve = cfg.get("solve") or {}
    # a null weight (w5: null, "automatic") is the rig_retarget default: an animation, E5 on
    weights = TransferWeights(*(float(d if w.get(k) is None else w[k]) for k, d in (
        ("w1", 1.0), ("w2", 1.0), ("w3", 2.0), ("w4", 1.0), ("w5", 1.0))))
    with torch.no_grad():
        target_ref = rig.forward(rig.default_params()).vertices[0].double()
    mt = build_transfer(src.reference, src.faces, target_ref, rig.faces, torch.as_tensor(arrays["markers"]).long(),
                        weights=weights, correspondence_options=c,
                        weld_tolerance=float(solve.get("weld_tolerance", 1e-6)),
                        proximity=float(solve.get("proximity", 0.01)), marker_source="transfer.npz markers",
                        progress=progress)
    frames = sorted(keyframes)
    with torch.no_grad():
        meshes = rig.forward(new_params[frames]).vertices
    return refine_transfer(mt.transfer, src.poses, torch.as_tensor(arrays["desired"]).double(),
                           {f: meshes[j] for j, f in enumerate(frames)}, previous_keyframes=previous,
                           progress=progress)


def refine_run(run_dir, keys, out=None, progress: bool = True, propagate: str = "rig"
               ) -> Tuple[pathlib.Path, dict]:
    """Refine a finished ``rig_recovery`` / ``rig_retarget`` run with keyframe edits, into a new run folder.

    Args:
        run_dir: the earlier run's folder (only read, never changed).
        keys: ``["FRAME:PARAM=VALUE", ...]`` or ``{frame: {param: value}}`` (0-based frames; values in the
            parameter's unit: radians, file units, weights). Values outside a parameter's bounds are refused.
        out: the new run folder (must not exist or be empty); default ``RUNNAME-refined-N`` beside ``run_dir``.
        progress: show progress bars.
        propagate: how the desired meshes follow the edits: ``"rig"`` (moved by the rig's displacement
            of the alpha-blended edits, any run) or ``"transfer"`` (``rig_retarget`` runs only: the
            motion transfer is rebuilt from the run's config and markers and re-solved with E5/E6
            around the edited keyframes' meshes, thesis eq. 3.10; slower: the correspondence is
            computed again).

    Returns:
        ``(new_run_dir, summary)``.

    Raises:
        InputError: not a run folder, a task refine does not handle, a malformed key, an unknown parameter, a
            frame out of range, a value outside its bounds. Nothing is written then.
        OutputError: ``out`` exists and is not empty.
    """
    from ..rig import save_animation
    from . import run_log, write_run_marker

    start = time.perf_counter()
    run_dir = pathlib.Path(run_dir)
    info = _read_json(run_dir / COMPLETE_MARKER) if is_run_folder(run_dir) else None
    if isinstance(info, dict) and info.get("task") == "cartoon":  # key-point corrections (2D)
        from .cartoon_refine import refine_cartoon_run
        return refine_cartoon_run(run_dir, keys, pathlib.Path(out) if out is not None else default_refined_dir(run_dir),
                                  progress=progress)
    edits_by_name = parse_keys(keys)
    if propagate not in ("rig", "transfer"):
        raise InputError(f"propagate: expected 'rig' or 'transfer', got {propagate!r}")
    task, cfg, rig, params, fps, arrays, metrics, rp, info = _load_run(run_dir)
    if propagate == "transfer" and task != "rig_retarget":
        raise InputError(f"{run_dir}: --propagate transfer needs a rig_retarget run (a motion transfer to re-run), "
                         f"this is a {task} run")
    n_frames = params.shape[0]
    edits = parse_keyframes(rig, edits_by_name, n_frames, where="--key")  # refuse bad edits before writing
    desired = torch.as_tensor(arrays["desired"], dtype=rig.dtype)
    if tuple(desired.shape) != (n_frames, rig.n_vertices, 3):
        raise InputError(f"{run_dir / _TASKS[task][1]}: desired: expected shape {n_frames}x{rig.n_vertices}x3, got "
                         f"{tuple(desired.shape)}")
    old = metrics.get("refinement", {}) if isinstance(metrics, dict) else {}
    previous = [int(k) for k in old.get("keyframes", []) if 0 <= int(k) < n_frames]
    rec = cfg.get("recovery") or {}
    solve = rec.get("solve") or None
    run_cfg = cfg.get("run") or {}
    out = pathlib.Path(out) if out is not None else default_refined_dir(run_dir)
    folder = RunFolder(out)  # refuses a non-empty output folder now, before the solve
    transfer_info = None
    if propagate == "transfer":
        new_keys = params.clone()
        for f, vals in edits.items():
            for i, v in vals.items():
                new_keys[f, i] = v
        tr = _refined_transfer(cfg, run_dir, arrays, rig, params, new_keys, list(edits), previous, progress)
        desired = tr.desired.to(rig.dtype)
        transfer_info = {"recomputed": tr.recomputed, "sweeps": tr.sweeps}
    res = refine_rig_params(rig, desired, params, edits_by_name, previous_keyframes=previous,
                            wu=float(rec.get("wu", 5000.0)), ws=float(rec.get("ws", 5e-4)), solve=solve,
                            propagate=propagate == "rig", threads=run_cfg.get("threads") or 1, progress=progress)

    section, npz_name, verts_key, anim_default = _TASKS[task]
    with torch.no_grad():
        verts = torch.cat([rig.forward(res.params[i:i + 64]).vertices for i in range(0, n_frames, 64)])
    diag = rig.diagonal
    err = (verts - res.desired).norm(dim=-1)
    str_edits = {str(f): e for f, e in sorted(edits_by_name.items())}
    record = {
        "from": str(run_dir.resolve()),
        "keys": [f"{f}:{n}={v:g}" for f, e in sorted(edits_by_name.items()) for n, v in e.items()],
        "edits": str_edits, "edited": res.edited, "keyframes": res.keyframes, "recomputed": res.recomputed,
        "spans": [list(s) for s in res.spans], "iterations": res.iterations,
        "vertex_error": {"max_relative": float(err.max() / diag), "mean_relative": float(err.mean() / diag),
                         "per_frame_max_relative": (err.max(-1).values / diag).tolist()},
        "max_param_change": float((res.params - params).abs().max()),
        "propagate": propagate, **({"transfer": transfer_info} if transfer_info else {}),
        "history": list(old.get("history", [])) + ([{k: old[k] for k in ("from", "keys") if k in old}] if old else []),
    }
    output = cfg.get("output") or {}
    names = list(rig.param_names)
    with folder:
        path = folder.path
        with run_log(path, "refine") as log:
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
            if output.get("glb", True):
                save_animation(rig, path / "retargeted.glb", res.params, fps=fps,
                               name=output.get("animation_name", anim_default))
            from ..render.curves import plot_param_curves
            edited_cols = sorted({names.index(n) for e in edits_by_name.values() for n in e})
            plot_param_curves(path / "refined_curves.png", [names[i] for i in edited_cols],
                              res.params[:, edited_cols], fps, before=params[:, edited_cols],
                              keyframes=res.keyframes, title="refined parameters (dashed: before)")
            if output.get("curves", True):
                scale = rig.param_scale
                moving = torch.maximum(res.params.max(0).values - res.params.min(0).values,
                                       params.max(0).values - params.min(0).values) / scale
                keep = torch.argsort(moving, descending=True)[:int(output.get("max_curves", 36))].sort().values
                plot_param_curves(path / "param_curves.png", [names[i] for i in keep], res.params[:, keep], fps,
                                  before=params[:, keep], keyframes=res.keyframes,
                                  title="refined rig parameters (dashed: before refinement)")
            if output.get("gif", True):
                _before_after_gif(path / "before_after.gif", before_verts, verts,
                                  arrays["faces"] if "faces" in arrays else rig.faces, output, fps, progress)
            record["seconds"] = time.perf_counter() - start
            write_json(path / "metrics.json", {**(metrics if isinstance(metrics, dict) else {}),
                                               "refinement": record})
            summary = {"refined from": str(run_dir), "edits": ", ".join(record["keys"]),
                       "keyframes": res.keyframes,
                       "recomputed": f"{len(res.recomputed)} of {n_frames} frames ({_ranges(res.recomputed)})",
                       "max vertex error": f"{record['vertex_error']['max_relative'] * 100:.3f} % of the diagonal"}
            write_run_marker(path, task=task, name=info.get("name", task), refined_from=str(run_dir.resolve()),
                             seconds=record["seconds"], summary=summary, warnings=[])
    return out, summary


def _before_after_gif(path: pathlib.Path, before, after, faces, output: dict, fps: float, progress: bool) -> None:
    """``before_after.gif``: the run's meshes before the edits | after, shaded, one camera for both."""
    import numpy as np

    from ..io.animation import write_gif
    from ..render.mesh3d import camera_bounds, render_meshes, side_by_side, view_rotation

    size = int(output.get("gif_size", 256))
    view = output.get("view", "front")
    both = torch.cat([torch.as_tensor(before, dtype=torch.float64), torch.as_tensor(after, dtype=torch.float64)])
    bounds = camera_bounds(both.numpy() @ np.asarray(view_rotation(view)).T)
    faces = torch.as_tensor(faces)
    a = render_meshes(before, faces, size=(size, size), view=view, color=(0.7, 0.7, 0.7), bounds=bounds,
                      progress=progress)
    b = render_meshes(after, faces, size=(size, size), view=view, bounds=bounds, progress=progress)
    write_gif(path, side_by_side(a, b), fps=output.get("gif_fps") or fps)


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
