"""``report.html``: one self-contained page per run folder, and an index page comparing runs.

The page links the run's own animations and plots by relative paths inside the folder (they are
megabytes; copying them into the page would double the folder) and embeds its own small pictures
(confidence plot, low-confidence thumbnails) as ``data:`` URIs. It has no script, no web font and
no external address: opened from the folder with a double click it works without a network, and
the folder can be moved or copied whole. Everything that comes from the user (names, paths, config
values, warnings) goes through Jinja2's autoescaping.
"""
from __future__ import annotations

import datetime
import json
import os
import pathlib
from typing import Any, Dict, Iterable, List, Mapping, Optional, Sequence

import numpy as np
import yaml

from ..core.errors import InputError
from ..io.files import write_text
from ..io.run_folder import COMPLETE_MARKER
from .targets import lookup, target_for

REPORT_NAME = "report.html"

# The animations a task writes, in the order the page shows them (side by side first), with what they show.
ANIMATIONS = {
    "side_by_side.gif": "source | target",
    "before_after.gif": "before the edits | after",
    "animation.gif": "the retargeted character",
    "overlay.gif": "capture: contour, frame-to-frame matches, tracked key-points",
    "debug_overlay.gif": "target mesh and handles over the rendered frames",
    "baseline.gif": "TPS baseline (what ARAP improves on)",
}
PLOTS = {
    "param_curves.png": "rig parameter curves",
    "refined_curves.png": "the edited parameters before (dashed) and after, keyframes marked",
    "spritesheet.png": "the target's frames as a sprite sheet",
}
# What the index page shows per task, besides the warning count.
KEY_METRICS = {
    "cartoon": ["capture.confidence_mean", "capture.ground_truth.mean_error_pct_of_diagonal",
                "retarget.arap.flipped_triangles_max", "retarget.arap_vs_baseline_energy_ratio"],
    "rig_recovery": ["vertex_error.max_relative", "vertex_error.mean_relative", "param_jitter.mean_second_difference"],
    "rig_retarget": ["recovery.vertex_error.max_relative", "recovery.vertex_error.mean_relative",
                     "parameter_ranges.worst_rotation_excess", "foot_skate.target"],
    "deformation_transfer": ["fit_residual_mean", "correspondence.orphans", "jitter.target_relative_to_diagonal"],
}
MAX_THUMBNAILS = 12
COLLAPSE_ROWS = 24
COLLAPSE_GROUPS = 8
VERSION_PACKAGES = ["torch", "numpy", "scipy", "kornia", "numba", "scikit-image", "trimesh", "pygltflib",
                    "imageio", "Pillow", "matplotlib", "PyYAML", "Jinja2"]


def environment_versions() -> Dict[str, str]:
    """The versions of Python, the package and its main dependencies (recorded in ``run.json``)."""
    import platform
    from importlib import metadata

    import torchretarget

    out = {"python": platform.python_version(), "torchretarget": torchretarget.__version__}
    for name in VERSION_PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def folder_outputs(folder: pathlib.Path) -> List[str]:
    """The top-level entries of a run folder (folders with a trailing ``/``), without the report and run.json."""
    return sorted(p.name + ("/" if p.is_dir() else "") for p in pathlib.Path(folder).iterdir()
                  if p.name not in (REPORT_NAME, COMPLETE_MARKER) and not p.name.startswith("."))


def _read(path: pathlib.Path, kind: str):
    try:
        text = path.read_text(encoding="utf-8")
        return json.loads(text) if kind == "json" else (text, yaml.safe_load(text))
    except FileNotFoundError:
        raise InputError(f"{path}: missing; the run folder is incomplete") from None
    except (OSError, UnicodeDecodeError, ValueError, yaml.YAMLError) as exc:
        raise InputError(f"{path}: cannot read it as {kind.upper()} ({exc})") from None


def finished_run(run_dir) -> pathlib.Path:
    """``run_dir`` as a path if it is a finished run folder with all its outputs, else a clear InputError.

    Raises:
        InputError: not a folder; no ``run.json`` or ``config.yaml`` (not a finished run); an output
            that ``run.json`` lists (or ``metrics.json``) deleted since, naming every missing one.
    """
    path = pathlib.Path(run_dir)
    if not path.is_dir():
        raise InputError(f"{path}: no such run folder")
    missing = [n for n in (COMPLETE_MARKER, "config.yaml") if not (path / n).is_file()]
    if missing:
        raise InputError(f"{path}: not a finished run folder: {' and '.join(missing)} missing (a run writes "
                         f"{COMPLETE_MARKER} last, when it completes)")
    record = _read(path / COMPLETE_MARKER, "json")
    listed = record.get("outputs") or ["metrics.json"]  # runs made before run.json listed its outputs
    gone = [n for n in listed if not (path / n.rstrip("/")).exists()]
    if gone:
        raise InputError(f"{path}: outputs of the run are missing: {', '.join(gone)} (listed in {COMPLETE_MARKER}; "
                         "deleted since the run?)")
    return path


def _flatten(data: Any, path: tuple = ()) -> Iterable[tuple]:
    """``(key path, value)`` of every leaf; paths stay tuples (metric keys may hold dots: ``Foot.L.rx``)."""
    if isinstance(data, Mapping):
        for key, value in data.items():
            yield from _flatten(value, path + (str(key),))
    else:
        yield path, data


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _leaves(values: list) -> Iterable[Any]:
    for v in values:
        if isinstance(v, list):
            yield from _leaves(v)
        else:
            yield v


def format_value(value: Any) -> str:
    """A metric as text: numbers to 4 significant digits, number lists as count and range, null as n/a."""
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, list):
        if not value:
            return "none"
        flat = list(_leaves(value))
        nums = [float(v) for v in flat if _number(v)]
        if len(nums) == len(flat) and nums:
            a = np.asarray(nums)
            return f"{len(value)} values: min {a.min():.4g}, mean {a.mean():.4g}, max {a.max():.4g}"
        text = ", ".join(str(v) for v in value[:20])
        return text + (f" ... ({len(value)} in all)" if len(value) > 20 else "")
    return str(value)


def _is_timing(parts: tuple) -> bool:
    return "timings" in parts or "seconds" in parts or parts[-1].endswith("_s")


def metric_tables(metrics: Mapping, config: Mapping) -> tuple:
    """``(sections, timings)``: metrics as rows grouped by their parent key, and the timing rows apart.

    More than ``COLLAPSE_GROUPS`` sibling groups are merged under their parent; a section of more
    than ``COLLAPSE_ROWS`` values (per-parameter spans...) is shown folded.
    """
    groups: Dict[tuple, list] = {}
    timings = []
    for path, value in _flatten(metrics):
        key = ".".join(path)
        if _is_timing(path) and _number(value):
            timings.append({"key": key, "value": f"{value:.3g} s"})
            continue
        target = target_for(key, value, config)
        groups.setdefault(path[:-1], []).append({
            "key": path[-1], "full_key": key, "value": format_value(value),
            "target": target[0] if target else "", "met": target[1] if target else None,
            "source": target[2] if target else ""})
    # many sibling groups (per-parameter spans...) become one folded section under their parent
    siblings: Dict[tuple, int] = {}
    for group in groups:
        if group:
            siblings[group[:-1]] = siblings.get(group[:-1], 0) + 1
    merged: Dict[str, list] = {}
    for group, rows in groups.items():
        if group and group[:-1] and siblings[group[:-1]] > COLLAPSE_GROUPS:
            rows = [{**r, "key": f"{group[-1]}.{r['key']}"} for r in rows]
            group = group[:-1]
        merged.setdefault(".".join(group) or "run", []).extend(rows)
    sections = [{"name": name, "rows": rows, "collapsed": len(rows) > COLLAPSE_ROWS,
                 "has_targets": any(r["target"] for r in rows)} for name, rows in merged.items()]
    return sections, timings


def confidence_section(path: pathlib.Path, config: Mapping) -> Optional[dict]:
    """Cartoon runs: the confidence plot and the low-confidence frames as thumbnails (from overlay.gif)."""
    from .figures import confidence_plot, gif_thumbnails

    capture = path / "capture.json"
    if not capture.is_file():
        return None
    cap = _read(capture, "json")
    conf = np.asarray(cap.get("confidence") or [], dtype=float)
    if conf.ndim != 2 or conf.size == 0:
        return None
    threshold = lookup(config, "capture.tracking.min_confidence")
    if not _number(threshold):  # a config written before the key existed: the schema's default
        from ..config.cartoon import TrackingSection
        threshold = TrackingSection().min_confidence
    threshold = float(threshold)
    names = list(cap.get("keypoint_names") or [])
    frames = list(cap.get("frames") or [])
    low_all = [int(f) for f in np.flatnonzero(conf.min(axis=1) < threshold)]
    low = sorted(sorted(low_all, key=lambda f: conf[f].min())[:MAX_THUMBNAILS])  # the worst ones, in order
    overlay = path / "overlay.gif"
    thumbs = gif_thumbnails(overlay, low) if overlay.is_file() and low else [None] * len(low)
    items = []
    for f, thumb in zip(low, thumbs):
        points = [f"{names[k] if k < len(names) else k} {conf[f, k]:.2f}" for k in np.flatnonzero(conf[f] < threshold)]
        items.append({"frame": f, "name": frames[f] if f < len(frames) else str(f), "thumb": thumb,
                      "points": ", ".join(points)})
    return {"plot": confidence_plot(conf, threshold, low_all), "threshold": threshold, "low": items,
            "n_low": len(low_all), "n_frames": int(conf.shape[0]), "mean": float(conf.mean())}


def _generator() -> str:
    import torchretarget

    return f"torchretarget {torchretarget.__version__}"


def _environment():
    import jinja2

    # autoescape on for every template: names, paths, config values and warnings are the user's text
    return jinja2.Environment(loader=jinja2.PackageLoader("torchretarget.report", "templates"),
                              autoescape=True, undefined=jinja2.StrictUndefined, trim_blocks=True,
                              lstrip_blocks=True)


def run_context(run_dir, record: Optional[Mapping] = None) -> dict:
    """What the page shows, read from the folder (``record``: run.json's content, given while it is written)."""
    path = pathlib.Path(run_dir)
    if record is None:
        path = finished_run(path)
        record = _read(path / COMPLETE_MARKER, "json")
    config_text, config = _read(path / "config.yaml", "yaml")
    config = config if isinstance(config, Mapping) else {}
    metrics = _read(path / "metrics.json", "json") if (path / "metrics.json").is_file() else {}
    sections, timings = metric_tables(metrics if isinstance(metrics, Mapping) else {}, config)
    if _number(record.get("seconds")):
        timings.insert(0, {"key": "whole run", "value": f"{record['seconds']:.3g} s"})
    gifs = sorted(p.name for p in path.glob("*.gif"))
    animations = [{"src": n, "caption": ANIMATIONS.get(n, n)} for n in
                  [n for n in ANIMATIONS if n in gifs] + [n for n in gifs if n not in ANIMATIONS]]
    pngs = sorted(p.name for p in path.glob("*.png"))
    plots = [{"src": n, "caption": PLOTS.get(n, n), "small": n == "spritesheet.png"} for n in
             [n for n in PLOTS if n in pngs] + [n for n in pngs if n not in PLOTS]]
    versions = record.get("versions")
    return {
        "generator": _generator(),
        "name": str(record.get("name") or config.get("name") or path.name),
        "task": str(record.get("task") or config.get("task") or "unknown"),
        "refined_from": record.get("refined_from"),
        "finished": datetime.datetime.fromtimestamp((path / "config.yaml").stat().st_mtime).strftime("%Y-%m-%d %H:%M"),
        "summary": [(str(k), format_value(v)) for k, v in (record.get("summary") or {}).items()],
        "animations": animations, "plots": plots,
        "confidence": confidence_section(path, config),
        "metric_sections": sections, "timings": timings,
        "warnings": [str(w) for w in record.get("warnings") or []],
        "config_text": config_text,
        "versions": sorted((versions or environment_versions()).items(), key=lambda kv: kv[0] != "torchretarget"),
        "versions_recorded": bool(versions),
        "outputs": record.get("outputs") or folder_outputs(path),
    }


def write_report(run_dir, record: Optional[Mapping] = None) -> pathlib.Path:
    """Write ``RUN/report.html`` (atomically) and return its path.

    Args:
        run_dir: a run folder; without ``record`` it must be a finished one (``run.json`` present,
            its outputs all there).
        record: the content of ``run.json`` when the page is written just before it (the run hook).

    Raises:
        InputError: not a finished run folder, or outputs missing (see :func:`finished_run`).
    """
    ctx = run_context(run_dir, record)
    html = _environment().get_template("run.html.j2").render(**ctx)
    return write_text(pathlib.Path(run_dir) / REPORT_NAME, html)


def key_metric_values(task: str, metrics: Mapping) -> Dict[str, Any]:
    """The task's key metrics (``KEY_METRICS``; none for a task it does not list) that ``metrics`` has,
    dotted key -> value, in the table's order."""
    flat = {".".join(path): value for path, value in _flatten(metrics)}
    return {key: flat[key] for key in KEY_METRICS.get(task, []) if key in flat}


def _key_metrics(task: str, metrics: Mapping, config: Mapping) -> List[tuple]:
    """``(key, value text, met or None)`` of the task's key metrics that the run has."""
    rows = []
    for key, value in key_metric_values(task, metrics).items():
        target = target_for(key, value, config)
        rows.append((key, format_value(value), target[1] if target else None))
    return rows


def write_index(run_dirs: Sequence, out) -> pathlib.Path:
    """An index page comparing finished runs: one row per run (thumbnail, task, key metrics, warnings).

    Args:
        run_dirs: finished run folders (each must have its ``report.html``: :func:`write_report` first).
        out: the index file (``.html``) or a folder to write ``index.html`` into.

    Links are relative to the index's folder, so the index works while it and the runs move together.
    """
    out = pathlib.Path(out)
    if out.suffix.lower() not in (".html", ".htm"):
        out = out / "index.html"
    base = out.parent.resolve()
    rows = []
    for run_dir in run_dirs:
        path = finished_run(run_dir)
        record = _read(path / COMPLETE_MARKER, "json")
        metrics = _read(path / "metrics.json", "json") if (path / "metrics.json").is_file() else {}
        config = _read(path / "config.yaml", "yaml")[1]
        gifs = [n for n in ANIMATIONS if (path / n).is_file()] + sorted(p.name for p in path.glob("*.gif"))
        pngs = [n for n in PLOTS if (path / n).is_file()]
        thumb = (gifs or pngs or [None])[0]

        def rel(name):
            return pathlib.PurePath(os.path.relpath(path.resolve() / name, base)).as_posix()

        seconds = record.get("seconds")
        rows.append({"name": str(record.get("name") or path.name), "folder": path.name,
                     "report": rel(REPORT_NAME), "thumb": rel(thumb) if thumb else None,
                     "task": str(record.get("task", "unknown")),
                     "seconds": f"{seconds:.3g} s" if _number(seconds) else "n/a",
                     "metrics": _key_metrics(str(record.get("task")), metrics if isinstance(metrics, Mapping) else {},
                                             config if isinstance(config, Mapping) else {}),
                     "warnings": len(record.get("warnings") or [])})
    html = _environment().get_template("index.html.j2").render(rows=rows, generator=_generator())
    return write_text(out, html)
