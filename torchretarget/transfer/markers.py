"""Marker pairs (source vertex, target vertex) that seed the correspondence.

Three spellings are read, all 0-based vertex indices:

* Sumner's ``.cons`` files: the first line is the pair count, then one ``source, target`` pair per
  line (commas or spaces).
* YAML files with a ``markers:`` list of ``"source:target"`` strings or ``[source, target]`` pairs
  (as ``markers-cat-lion.yml``); other keys in the file are ignored.
* Inline lists: ``[[s, t], ...]``, ``["s:t", ...]`` or an ``(M, 2)`` array/tensor.
"""
from __future__ import annotations

import pathlib
import re
from typing import Optional, Sequence, Union

import numpy as np
import torch

from ..core.errors import InputError

MIN_MARKERS = 3  # fewer cannot fix a rotation and a scale


def _parse_pair(item, where: str) -> tuple:
    if isinstance(item, str):
        parts = [p for p in re.split(r"[:,\s]+", item.strip()) if p]
    elif isinstance(item, (list, tuple, np.ndarray)):
        parts = list(item)
    else:
        raise InputError(f"{where}: expected 'source:target' or [source, target], got {item!r}")
    if len(parts) != 2:
        raise InputError(f"{where}: expected two vertex indices (source, target), got {item!r}")
    out = []
    for p in parts:
        try:
            f = float(p)
        except (TypeError, ValueError):
            raise InputError(f"{where}: expected integer vertex indices, got {item!r}") from None
        if not float(f).is_integer():
            raise InputError(f"{where}: expected integer vertex indices, got {item!r}")
        out.append(int(f))
    return tuple(out)


def read_cons(path) -> torch.Tensor:
    """Read Sumner's ``.cons`` marker file: a count line, then ``source, target`` per line.

    Returns:
        ``(M, 2)`` int64 (source vertex, target vertex).

    Raises:
        InputError: missing file, malformed line (named by number) or a count that does not match.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise InputError(f"{path}: marker file not found")
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read marker file ({exc})") from None
    rows = [(i + 1, ln.split("#")[0].strip()) for i, ln in enumerate(lines)]
    rows = [(i, ln) for i, ln in rows if ln]
    if not rows:
        raise InputError(f"{path}: marker file is empty")
    count = None
    first_no, first = rows[0]
    if re.fullmatch(r"\d+", first):
        count = int(first)
        rows = rows[1:]
    pairs = [_parse_pair(ln, f"{path}, line {no}") for no, ln in rows]
    if count is not None and count != len(pairs):
        raise InputError(f"{path}: line {first_no} announces {count} marker pairs, the file holds {len(pairs)}")
    return torch.tensor(pairs, dtype=torch.int64).reshape(-1, 2)


def read_marker_yaml(path) -> torch.Tensor:
    """Read a YAML marker file whose ``markers`` key lists ``"source:target"`` or ``[source, target]``."""
    import yaml

    path = pathlib.Path(path)
    if not path.is_file():
        raise InputError(f"{path}: marker file not found")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise InputError(f"{path}: cannot read marker YAML ({exc.__class__.__name__})") from None
    items = data.get("markers") if isinstance(data, dict) else data
    if not isinstance(items, list):
        raise InputError(f"{path}: expected a 'markers' list of 'source:target' entries, got {type(items).__name__}")
    pairs = [_parse_pair(it, f"{path}: markers[{i}]") for i, it in enumerate(items)]
    return torch.tensor(pairs, dtype=torch.int64).reshape(-1, 2)


def load_markers(spec: Union[str, pathlib.Path, Sequence, np.ndarray, torch.Tensor]) -> torch.Tensor:
    """Marker pairs from a file (``.cons``, ``.yml``/``.yaml``, other text as ``.cons``) or an inline list.

    Returns:
        ``(M, 2)`` int64 (source vertex, target vertex), 0-based, unvalidated against meshes (see
        :func:`validate_markers`).
    """
    if isinstance(spec, (str, pathlib.Path)):
        path = pathlib.Path(spec)
        if path.suffix.lower() in (".yml", ".yaml"):
            return read_marker_yaml(path)
        return read_cons(path)
    if isinstance(spec, torch.Tensor):
        arr = spec.detach().cpu()
        if arr.is_floating_point() and not bool((arr == arr.round()).all()):
            raise InputError("markers: expected integer vertex indices, got non-integer values")
        arr = arr.long()
    elif isinstance(spec, np.ndarray) and spec.dtype.kind in "iuf":
        arr = torch.as_tensor(spec)
        if arr.is_floating_point() and not bool((arr == arr.round()).all()):
            raise InputError("markers: expected integer vertex indices, got non-integer values")
        arr = arr.long()
    else:
        try:
            items = list(spec)
        except TypeError:
            raise InputError(f"markers: expected a file path or a list of pairs, got {type(spec).__name__}") from None
        arr = torch.tensor([_parse_pair(it, f"markers[{i}]") for i, it in enumerate(items)],
                           dtype=torch.int64).reshape(-1, 2)
    if arr.dim() != 2 or arr.shape[1] != 2:
        raise InputError(f"markers: expected shape Mx2 (source vertex, target vertex), got {tuple(arr.shape)}")
    return arr


def validate_markers(markers: torch.Tensor, n_source: int, n_target: int, *, source: Optional[str] = None,
                     min_markers: int = MIN_MARKERS) -> torch.Tensor:
    """Check marker pairs against the meshes' vertex counts.

    Args:
        markers: ``(M, 2)`` (source vertex, target vertex).
        n_source: vertices of the source mesh. n_target: vertices of the target mesh.
        source: where the markers came from (a file name) for messages; default ``"markers"``.
        min_markers: fewest pairs accepted.

    Returns:
        The markers, int64, with exact duplicate rows removed.

    Raises:
        InputError: too few pairs, indices out of range, or one source vertex sent to two targets.
    """
    where = str(source) if source is not None else "markers"
    markers = load_markers(markers) if not isinstance(markers, torch.Tensor) else markers.long()
    if markers.dim() != 2 or markers.shape[1] != 2:
        raise InputError(f"{where}: expected shape Mx2 (source vertex, target vertex), got {tuple(markers.shape)}")
    for col, n, side in ((0, n_source, "source"), (1, n_target, "target")):
        bad = torch.nonzero((markers[:, col] < 0) | (markers[:, col] >= n)).flatten()
        if bad.numel():
            i = int(bad[0])
            raise InputError(f"{where}: pair {i} has {side} vertex {int(markers[i, col])}, expected 0..{n - 1} "
                             f"(the {side} mesh has {n} vertices; indices are 0-based)")
    uniq = torch.unique(markers, dim=0)
    # keep the file's order while dropping exact repeats
    seen, keep = set(), []
    for i, (s, t) in enumerate(markers.tolist()):
        if (s, t) not in seen:
            seen.add((s, t))
            keep.append(i)
    markers = markers[keep]
    src = markers[:, 0]
    vals, counts = torch.unique(src, return_counts=True)
    if bool((counts > 1).any()):
        s = int(vals[counts > 1][0])
        targets = markers[src == s, 1].tolist()
        raise InputError(f"{where}: source vertex {s} is paired with several target vertices {targets}; "
                         "expected one target per source marker")
    if uniq.shape[0] < min_markers:
        raise InputError(f"{where}: expected at least {min_markers} distinct marker pairs, got {uniq.shape[0]}")
    return markers
