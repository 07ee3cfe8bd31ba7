"""Dataclass schemas for YAML configs: defaults, validation, overrides, documentation.

A config section is a dataclass whose fields are declared with :func:`option`, which carries the
default, a one-line doc, and range or choice constraints. :func:`from_dict` builds a section from
plain data (as loaded by ``yaml.safe_load``), refusing unknown keys with their dotted path and
checking types and ranges. Fields typed :class:`pathlib.Path` are resolved relative to the config
file's folder; URLs are refused. The same metadata produces the config reference in the README
(:func:`describe`), so the docs cannot drift from the code.
"""
from __future__ import annotations

import dataclasses
import math
import pathlib
import typing
from typing import Any, Dict, List, Optional, Tuple, Union

from ..core.errors import ConfigError

_MISSING = dataclasses.MISSING


def option(default: Any = _MISSING, doc: str = "", *, min: Optional[float] = None, max: Optional[float] = None,
           choices: Optional[Tuple[Any, ...]] = None, exclusive_min: bool = False, required: bool = False):
    """Declare a config field with its default, documentation and constraints.

    Mutable defaults (lists, dicts, dataclass instances) are copied per instance.
    """
    meta = {"doc": doc, "min": min, "max": max, "choices": choices, "exclusive_min": exclusive_min,
            "required": required}
    if default is _MISSING:
        return dataclasses.field(default=None, metadata={**meta, "required": True})
    if isinstance(default, (list, dict)) or dataclasses.is_dataclass(default):
        import copy
        return dataclasses.field(default_factory=lambda: copy.deepcopy(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _type_name(tp) -> str:
    origin = typing.get_origin(tp)
    if tp is type(None):
        return "null"
    if origin is Union:
        return " or ".join(_type_name(a) for a in typing.get_args(tp))
    if origin in (list, List):
        (arg,) = typing.get_args(tp) or (Any,)
        return f"list of {_type_name(arg)}"
    if origin in (tuple, Tuple):
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"list of {_type_name(args[0])}"
        return f"list of {len(args)} ({', '.join(_type_name(a) for a in args)})"
    if origin in (dict, Dict):
        k, v = typing.get_args(tp) or (Any, Any)
        return f"mapping of {_type_name(k)} to {_type_name(v)}"
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if dataclasses.is_dataclass(tp):
        return "mapping (section)"
    if tp is pathlib.Path:
        return "path"
    return getattr(tp, "__name__", str(tp))


def _describe_value(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def _convert(value: Any, tp, where: str, base_dir: Optional[pathlib.Path]):
    """Check and convert ``value`` to type ``tp``; ``where`` is the dotted key for messages."""
    origin = typing.get_origin(tp)
    if tp is Any:
        return value
    if origin is Union:
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        concrete = [a for a in args if a is not type(None)]
        if len(concrete) == 1:  # Optional[X]: X's own message is the precise one
            return _convert(value, concrete[0], where, base_dir)
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, where, base_dir)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(f"{where}: expected {_type_name(tp)}, got {_describe_value(value)}")
    if origin is typing.Literal:
        allowed = typing.get_args(tp)
        if value not in allowed:
            raise ConfigError(f"{where}: expected one of {', '.join(map(repr, allowed))}, got {_describe_value(value)}")
        return value
    if origin in (list, List) or (origin in (tuple, Tuple) and typing.get_args(tp)[-1:] == (Ellipsis,)):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected {_type_name(tp)}, got {_describe_value(value)}")
        (arg,) = typing.get_args(tp)[:1] or (Any,)
        out = [_convert(v, arg, f"{where}[{i}]", base_dir) for i, v in enumerate(value)]
        return tuple(out) if origin in (tuple, Tuple) else out
    if origin in (tuple, Tuple):
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)) or len(value) != len(args):
            raise ConfigError(f"{where}: expected {_type_name(tp)}, got {_describe_value(value)}")
        return tuple(_convert(v, a, f"{where}[{i}]", base_dir) for i, (v, a) in enumerate(zip(value, args)))
    if origin in (dict, Dict):
        kt, vt = typing.get_args(tp) or (Any, Any)
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected {_type_name(tp)}, got {_describe_value(value)}")
        return {_convert(k, kt, f"{where} (key {k!r})", base_dir): _convert(v, vt, f"{where}.{k}", base_dir)
                for k, v in value.items()}
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping (section), got {_describe_value(value)}")
        return from_dict(tp, value, where, base_dir)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {_describe_value(value)}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise ConfigError(f"{where}: expected an integer, got {_describe_value(value)}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {_describe_value(value)}")
        if not math.isfinite(value):
            raise ConfigError(f"{where}: expected a finite number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {_describe_value(value)}")
        return value
    if tp is pathlib.Path:
        if not isinstance(value, (str, pathlib.PurePath)):
            raise ConfigError(f"{where}: expected a path (string), got {_describe_value(value)}")
        text = str(value)
        if "://" in text:
            raise ConfigError(f"{where}: expected a local path, got the URL {text!r} (nothing is downloaded)")
        p = pathlib.Path(text).expanduser()
        if not p.is_absolute() and base_dir is not None:
            p = base_dir / p
        return p
    raise TypeError(f"unsupported config type {tp!r} at {where}")


def _check_range(value: Any, meta: dict, where: str) -> None:
    if value is None:
        return
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError(f"{where}: expected one of {', '.join(map(repr, choices))}, got {_describe_value(value)}")
    values = value if isinstance(value, (list, tuple)) else [value]
    for v in values:
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            continue
        lo, hi = meta.get("min"), meta.get("max")
        if lo is not None and (v < lo or (meta.get("exclusive_min") and v <= lo)):
            op = ">" if meta.get("exclusive_min") else ">="
            raise ConfigError(f"{where}: expected a value {op} {lo}, got {v!r}")
        if hi is not None and v > hi:
            raise ConfigError(f"{where}: expected a value <= {hi}, got {v!r}")


def from_dict(cls, data: Optional[dict], where: str = "", base_dir: Optional[pathlib.Path] = None):
    """Build dataclass ``cls`` from ``data``, refusing unknown keys by their dotted path."""
    data = {} if data is None else data
    if not isinstance(data, dict):
        raise ConfigError(f"{where or 'config'}: expected a mapping, got {_describe_value(data)}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for key in data:
        if key not in fields:
            near = [k for k in fields if k.startswith(str(key)[:3])]
            hint = f" (did you mean {', '.join(near)}?)" if near else ""
            known = ", ".join(fields)
            raise ConfigError(f"{_join(where, key)}: unknown key{hint}; known keys here: {known}")
    kwargs = {}
    for name, f in fields.items():
        key = _join(where, name)
        if name in data:
            value = _convert(data[name], hints[name], key, base_dir)
        elif f.metadata.get("required"):
            raise ConfigError(f"{key}: required key is missing ({f.metadata.get('doc', '')})".rstrip(" ()"))
        else:
            value = f.default_factory() if f.default_factory is not _MISSING else f.default
            if isinstance(value, pathlib.Path) and not value.is_absolute() and base_dir is not None:
                value = base_dir / value
        _check_range(value, f.metadata, key)
        kwargs[name] = value
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if callable(validate):
        validate(where)
    return obj


def _join(where: str, key: Any) -> str:
    return f"{where}.{key}" if where else str(key)


def to_dict(obj) -> Any:
    """Plain data (YAML-safe) for a config dataclass, paths as strings."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): to_dict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, pathlib.PurePath):
        return str(obj)
    return obj


def set_dotted(data: dict, dotted: str, value: Any) -> None:
    """Set ``data[a][b][c] = value`` for ``dotted = "a.b.c"``, creating sections on the way."""
    keys = dotted.split(".")
    node = data
    for i, k in enumerate(keys[:-1]):
        nxt = node.get(k)
        if nxt is None:
            nxt = node[k] = {}
        elif not isinstance(nxt, dict):
            raise ConfigError(f"--set {dotted}: {'.'.join(keys[:i + 1])} is not a section")
        node = nxt
    node[keys[-1]] = value


def describe(cls, prefix: str = "") -> List[Tuple[str, str, str, str]]:
    """Rows ``(key, type, default, doc)`` for every field of ``cls``, nested sections expanded."""
    rows = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        key = _join(prefix, f.name)
        tp = hints[f.name]
        inner = [a for a in typing.get_args(tp) if a is not type(None)] if typing.get_origin(tp) is Union else [tp]
        if len(inner) == 1 and dataclasses.is_dataclass(inner[0]):
            rows.append((key, "section", "", f.metadata.get("doc", "")))
            rows.extend(describe(inner[0], key))
            continue
        if f.metadata.get("required"):
            default = "required"
        else:
            value = f.default_factory() if f.default_factory is not _MISSING else f.default
            default = repr(to_dict(value)) if value is not None else "null"
        doc = f.metadata.get("doc", "")
        lo, hi = f.metadata.get("min"), f.metadata.get("max")
        if lo is not None or hi is not None:
            op = ">" if f.metadata.get("exclusive_min") else ">="
            rng = " and ".join(s for s in ([f"{op} {lo}"] if lo is not None else []) + ([f"<= {hi}"] if hi is not None else []))
            doc = f"{doc} ({rng})" if doc else rng
        rows.append((key, _type_name(tp), default, doc))
    return rows
