"""Loading a YAML config file into the dataclass of its task."""
from __future__ import annotations

import importlib
import pathlib
from typing import Any, Iterable, Optional, Sequence

import yaml

from ..core.errors import ConfigError
from .schema import from_dict, set_dotted, to_dict

# task name -> (config module, config class, pipeline module). Pipelines expose ``run(cfg, out_dir)``.
TASKS = {
    "cartoon": ("torchretarget.config.cartoon", "CartoonConfig", "torchretarget.pipelines.cartoon"),
    "rig_recovery": ("torchretarget.config.rig_recovery", "RigRecoveryConfig", "torchretarget.pipelines.rig_recovery"),
    "deformation_transfer": ("torchretarget.config.deformation_transfer", "DeformationTransferConfig",
                             "torchretarget.pipelines.deformation_transfer"),
    "rig_retarget": ("torchretarget.config.rig_retarget", "RigRetargetConfig", "torchretarget.pipelines.rig_retarget"),
    "motion_to_drawing": ("torchretarget.config.motion_to_drawing", "MotionToDrawingConfig",
                          "torchretarget.pipelines.motion_to_drawing"),
}


def available_tasks() -> list:
    """The task names whose config modules are present in this installation."""
    out = []
    for name, (mod, _, _) in TASKS.items():
        if importlib.util.find_spec(mod) is not None:
            out.append(name)
    return out


def config_class(task: Any, where: str = "task"):
    """The config dataclass for ``task``, with a clear error for unknown tasks."""
    tasks = available_tasks()
    if task not in tasks:
        raise ConfigError(f"{where}: expected one of {', '.join(map(repr, tasks))}, got {task!r}")
    mod, cls, _ = TASKS[task]
    return getattr(importlib.import_module(mod), cls)


def pipeline_module(task: str):
    return importlib.import_module(TASKS[task][2])


def parse_override(text: str) -> tuple:
    """``"capture.n_points=200"`` -> ``("capture.n_points", 200)``; the value is parsed as YAML."""
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected KEY=VALUE, e.g. capture.contour.n_points=200")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise ConfigError(f"--set {text!r}: expected a dotted key before '=', got {key!r}")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError as exc:
        raise ConfigError(f"--set {key}: value {raw!r} is not valid YAML ({exc.__class__.__name__})") from None
    return key, value


def read_yaml(path: pathlib.Path) -> Any:
    """Read a YAML file with ``yaml.safe_load``, errors naming the file and line."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read config ({exc})") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or exc.__class__.__name__
        raise ConfigError(f"{path}: invalid YAML{at}: {problem}") from None


def config_from_data(data: Any, base_dir: Optional[pathlib.Path] = None, overrides: Sequence[str] = (),
                     source: str = "config"):
    """Validate plain ``data`` (with its ``task`` key) into the task's config dataclass."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping at the top level, got {type(data).__name__}")
    data = dict(data)
    for text in overrides:
        key, value = parse_override(text)
        set_dotted(data, key, value)
    if "task" not in data:
        raise ConfigError(f"{source}: task: required key is missing (one of {', '.join(available_tasks())})")
    cls = config_class(data["task"])
    try:
        return from_dict(cls, data, "", base_dir)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def load_config(path, overrides: Iterable[str] = ()):
    """Load and validate the config at ``path``; relative paths inside resolve against its folder."""
    path = pathlib.Path(path)
    data = read_yaml(path)
    return config_from_data(data, path.resolve().parent, list(overrides), source=str(path))


def load_run_config(path, overrides: Iterable[str] = ()):
    """What ``torchretarget run CONFIG --set ...`` runs (and each shot of ``torchretarget batch``): the config
    at ``path`` loaded with ``overrides``, every input path it names checked to exist."""
    cfg = load_config(path, overrides)
    check_inputs(cfg, pathlib.Path(path).resolve().parent, str(path))
    return cfg


def check_inputs(cfg, base_dir: Optional[pathlib.Path] = None, source: Optional[str] = None) -> None:
    """Check that every input path of ``cfg`` (every field typed as a path: files, folders, glob patterns,
    lists of them) names something that exists, before anything runs.

    Args:
        base_dir: the folder relative paths were resolved against (the config's); named in the error of
            a path under it, so that a relative ``--set`` path's error says where it was looked for.
        source: the config file's name, for that message.

    Raises:
        ConfigError: the first path that names nothing, with its dotted key.
    """
    import dataclasses
    import glob

    def missing(p: pathlib.Path) -> bool:
        text = str(p)
        return not glob.glob(text) if glob.has_magic(text) else not p.exists()

    def where_found(p: pathlib.Path) -> str:
        if base_dir is None:
            return ""
        try:
            rel = p.relative_to(base_dir.resolve() if p.is_absolute() else base_dir)
        except ValueError:
            return ""
        return f" ('{rel.as_posix()}' relative to {source or 'the config'}'s folder, {base_dir})"

    def walk(obj, prefix: str) -> None:
        for f in dataclasses.fields(obj):
            value, where = getattr(obj, f.name), f"{prefix}{f.name}"
            if dataclasses.is_dataclass(value):
                walk(value, where + ".")
                continue
            paths = value if isinstance(value, list) else [value]
            for i, p in enumerate(paths):
                if isinstance(p, pathlib.Path) and missing(p):
                    key = f"{where}[{i}]" if isinstance(value, list) else where
                    what = f"no file matches {p}" if glob.has_magic(str(p)) else f"{p} not found"
                    raise ConfigError(f"{source + ': ' if source else ''}{key}: {what}{where_found(p)}")

    walk(cfg, "")
    run = getattr(cfg, "run", None)
    if run is not None:  # the device too: what can be checked without running
        from .common import check_device
        check_device(run.device)


def dump_config(cfg) -> str:
    """The resolved config as YAML text (every default written out)."""
    return yaml.safe_dump(to_dict(cfg), sort_keys=False)
