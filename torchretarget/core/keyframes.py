"""Keyframe edits, parsed once for every refiner: ``--key FRAME:NAME=VALUE``, a ``--keys`` YAML file, or a
mapping ``{frame: {name: value}}`` from the API.

One set of rules: a frame is a 0-based integer (``2.5`` and ``"2.5"`` are refused, never truncated);
a value is a number (a rig parameter) or two numbers ``X,Y`` / ``[x, y]`` (a cartoon key-point, pixels).
Every edit keeps the label of where it came from (``--key '6:l_hand=1,2'``, ``edits.yaml:3``), so an
error found later (an unknown name, a frame out of range) can name the flag or the file and line.
"""
from __future__ import annotations

import math
import numbers
import pathlib
import re
from dataclasses import dataclass
from typing import Dict, Iterable, List, Literal, Mapping, Optional, Sequence, Tuple, Union

from .errors import InputError

Value = Union[float, Tuple[float, float]]
Kind = Literal["param", "point"]

_KEY = re.compile(r"^\s*([^:]*?)\s*:\s*([^=]*?)\s*=\s*(.*?)\s*$")
_EXAMPLES = {"param": "FRAME:PARAM=VALUE, e.g. 6:LowerLeg.L.rx=0.4",
             "point": "FRAME:KEYPOINT=X,Y for a cartoon run, e.g. 6:l_hand=140,120"}


@dataclass(frozen=True)
class KeyEdit:
    """One edit: ``value`` of ``name`` held at ``frame``; ``where`` says where it was written."""

    frame: int
    name: str
    value: Value
    where: str


def frame_index(frame, where: str, n_frames: Optional[int] = None) -> int:
    """``frame`` as a 0-based frame index: an integer, an integral float or a string of digits.

    Raises:
        InputError: anything else (``2.5``, ``"six"``, ``True``), or a frame outside ``[0, n_frames)``.
    """
    f = None
    if isinstance(frame, numbers.Integral) and not isinstance(frame, bool):
        f = int(frame)
    elif isinstance(frame, numbers.Real) and not isinstance(frame, bool) and float(frame).is_integer():
        f = int(frame)
    elif isinstance(frame, str) and re.fullmatch(r"\s*-?\d+\s*", frame):
        f = int(frame)
    if f is None:
        raise InputError(f"{where}: frame {frame!r} is not an integer frame index (0-based)")
    if n_frames is not None and not 0 <= f < n_frames:
        raise InputError(f"{where}: frame {f} is out of range: the clip has {n_frames} frames (0..{n_frames - 1})")
    return f


def _number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(float(v))


def _value(value, kind: Kind, where: str) -> Value:
    """A parsed value (``"0.4"``, ``"140,120"``, ``0.4``, ``[140, 120]``) checked against ``kind``."""
    if isinstance(value, str):
        parts = [p.strip() for p in value.split(",")]
        try:
            nums = [float(p) for p in parts]
        except ValueError:
            nums = None
        if nums is None or not all(math.isfinite(n) for n in nums):
            if kind == "point":
                raise InputError(f"{where}: expected {_EXAMPLES['point']}; X,Y must be numbers (pixels), got "
                                 f"{value!r}")
            raise InputError(f"{where}: value {value!r} is not a number")
        value = nums[0] if len(nums) == 1 else nums
    if kind == "param":
        if _number(value):
            return float(value)
        raise InputError(f"{where}: expected a number (a rig parameter's value), got {value!r}")
    if isinstance(value, (list, tuple)) and len(value) == 2 and all(_number(v) for v in value):
        return (float(value[0]), float(value[1]))
    raise InputError(f"{where}: expected a position X,Y (two numbers, pixels), got {value!r}")


def parse_key(text: str, kind: Kind, where: Optional[str] = None) -> KeyEdit:
    """``"6:Middle.rz=0.4"`` (``kind="param"``) or ``"6:l_hand=140,120"`` (``kind="point"``) as a :class:`KeyEdit`.

    Raises:
        InputError: not of the form ``FRAME:NAME=VALUE``, a frame that is not an integer, a value of the
            wrong kind; the message names ``where`` (default: ``--key 'TEXT'``).
    """
    where = where or f"--key {str(text)!r}"
    m = _KEY.match(str(text))
    if m is None or not m.group(1) or not m.group(2) or not m.group(3):
        raise InputError(f"{where}: expected {_EXAMPLES[kind]}")
    return KeyEdit(frame_index(m.group(1), where), m.group(2), _value(m.group(3), kind, where), where)


def keys_from_file(path) -> List[KeyEdit]:
    """The edits of a YAML file, each labelled ``FILE:LINE``.

    The file maps frames (0-based) to ``{name: value}``: a number for a rig parameter, ``[x, y]``
    (pixels) for a cartoon key-point::

        6: {LowerLeg.L.rx: 0.4, Middle.rz: -0.2}
        12: {l_hand: [140, 120]}

    Values are checked for being a number or a pair here; whether that suits the run is checked by
    :func:`parse_keys` (with ``kind``).

    Raises:
        InputError: the file is missing or unreadable, is not such a mapping, a frame that is not an
            integer, a value that is neither a number nor ``[x, y]`` (naming the file and line).
    """
    import yaml

    path = pathlib.Path(path)
    try:
        text = path.read_text(encoding="utf-8")
        loader = yaml.SafeLoader(text)
        try:
            root = loader.get_single_node()
        finally:
            loader.dispose()
    except FileNotFoundError:
        raise InputError(f"{path}: no such keys file") from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise InputError(f"{path}: cannot read the keys file: {exc}") from None

    def build(node):
        return yaml.SafeLoader("").construct_object(node, deep=True)

    if not isinstance(root, yaml.MappingNode) or not root.value:
        got = "nothing" if root is None else type(build(root)).__name__
        raise InputError(f"{path}: expected a mapping FRAME: {{NAME: VALUE}}, got {got}")
    out: List[KeyEdit] = []
    for frame_node, edits_node in root.value:
        where = f"{path}:{frame_node.start_mark.line + 1}"
        frame = build(frame_node)
        if isinstance(frame, str) or isinstance(frame, bool):
            raise InputError(f"{where}: frame {frame!r}: expected a 0-based frame number")
        f = frame_index(frame, where)
        if not isinstance(edits_node, yaml.MappingNode) or not edits_node.value:
            raise InputError(f"{where}: frame {f}: expected a mapping {{NAME: VALUE}}, got {build(edits_node)!r}")
        for name_node, value_node in edits_node.value:
            line = f"{path}:{name_node.start_mark.line + 1}"
            name, value = build(name_node), build(value_node)
            if _number(value):
                out.append(KeyEdit(f, str(name), float(value), line))
            elif isinstance(value, (list, tuple)) and len(value) == 2 and all(_number(v) for v in value):
                out.append(KeyEdit(f, str(name), (float(value[0]), float(value[1])), line))
            else:
                raise InputError(f"{line}: frame {f}, {name}: expected a number (rig parameter) or [x, y] "
                                 f"(key-point), got {value!r}")
    return out


KeysLike = Union[str, KeyEdit, Sequence[Union[str, KeyEdit]], Mapping]


def parse_keys(keys: KeysLike, kind: Kind, where: str = "keys") -> List[KeyEdit]:
    """Every form of keyframe edits as a list of :class:`KeyEdit`, checked against ``kind``.

    Args:
        keys: ``"FRAME:NAME=VALUE"`` strings, :class:`KeyEdit` (e.g. from :func:`keys_from_file`), a mix,
            or a mapping ``{frame: {name: value}}``.
        kind: ``"param"`` (rig runs: a number per edit) or ``"point"`` (cartoon runs: ``(x, y)`` pixels).
        where: the label of a mapping's entries in errors (``keys[6].l_hand``).

    Raises:
        InputError: a malformed edit (naming where it was written), no edit at all.
    """
    out: List[KeyEdit] = []
    if isinstance(keys, Mapping):
        for frame, edits in keys.items():
            f = frame_index(frame, where)
            if not isinstance(edits, Mapping) or not edits:
                raise InputError(f"{where}[{f}]: expected a non-empty mapping {{name: value}}, got {edits!r}")
            for name, value in edits.items():
                label = f"{where}[{f}].{name}"
                out.append(KeyEdit(f, str(name), _value(value, kind, label), label))
    else:
        for key in [keys] if isinstance(keys, (str, KeyEdit)) else keys:
            if isinstance(key, KeyEdit):
                out.append(KeyEdit(key.frame, key.name, _value(key.value, kind, key.where), key.where))
            else:
                out.append(parse_key(key, kind))
    if not out:
        raise InputError(f"{where}: expected at least one edit {_EXAMPLES[kind].split(',')[0]}, got none")
    return out


def as_mapping(edits: Iterable[KeyEdit]) -> Dict[int, Dict[str, Value]]:
    """``{frame: {name: value}}`` of the edits (a later edit of the same frame and name wins)."""
    out: Dict[int, Dict[str, Value]] = {}
    for e in edits:
        out.setdefault(e.frame, {})[e.name] = e.value
    return out


def check_edits(edits: Sequence[KeyEdit], check) -> None:
    """Call ``check(edit, where)`` on every edit, ``where`` the label its errors start with: ``--key`` for
    a flag (as before), ``key`` for an edit of a file or mapping, whose errors then start with the
    edit's own label (``edits.yaml:3: key[6]: ...``)."""
    for e in edits:
        flag = e.where.startswith("--key")
        try:
            check(e, "--key" if flag else "key")
        except InputError as exc:
            if flag:
                raise
            raise InputError(f"{e.where}: {exc}") from None


def key_texts(edits: Mapping[int, Mapping[str, Value]]) -> List[str]:
    """``{6: {"Middle.rz": 0.4}}`` as ``["6:Middle.rz=0.4"]`` (``6:l_hand=140,120`` for a key-point), by frame."""
    return [f"{f}:{n}=" + (f"{v[0]:g},{v[1]:g}" if isinstance(v, tuple) else f"{v:g}")
            for f, e in sorted(edits.items()) for n, v in e.items()]
