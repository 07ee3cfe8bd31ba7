"""Marker pairs (source vertex, target vertex) that seed the correspondence.

Three spellings are read, all 0-based vertex indices:

* Sumner's ``.cons`` files: the first line is the pair count, then one ``source, target`` pair per
  line (commas or spaces).
* YAML files with a ``markers:`` list of ``"source:target"`` strings or ``[source, target]`` pairs
  (as ``markers-cat-lion.yml``); other keys in the file are ignored.
* Inline lists: ``[[s, t], ...]``, ``["s:t", ...]`` or an ``(M, 2)`` array/tensor.

Without any, :func:`shared_joint_markers` places pairs from the joints two rigs name alike.
"""
from __future__ import annotations

import math
import pathlib
import re
from typing import Dict, Optional, Sequence, Union

import numpy as np
import torch

from ..core.errors import InputError

MIN_MARKERS = 3  # fewer cannot fix a rotation and a scale
# the six axis directions markers are looked for in, from each shared joint
_AXES = torch.tensor([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=torch.float64)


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


def bind_pose(rig) -> tuple:
    """``(vertices (V, 3), joints (J, 3))`` float64 of the rig at its default parameters."""
    with torch.no_grad():
        out = rig.forward(rig.default_params())
    return out.vertices[0].double(), out.joints[0].double()


def _joint_markers(vertices: torch.Tensor, joints: torch.Tensor, directions: bool) -> Dict[tuple, int]:
    """Per joint ``k``: key ``(k, -1)`` the vertex nearest to it; with ``directions``, keys ``(k, a)``
    the vertex, among those nearest to joint ``k`` (of these joints), whose direction from the joint
    is closest to axis ``a`` (kept within 25 degrees)."""
    dist = torch.cdist(vertices, joints)
    out = {(k, -1): int(dist[:, k].argmin()) for k in range(joints.shape[0])}
    if directions:
        owner = dist.argmin(1)
        for k in range(joints.shape[0]):
            cand = torch.nonzero(owner == k).flatten()
            if cand.numel() == 0:
                continue
            d = vertices[cand] - joints[k]
            d = d / d.norm(dim=1, keepdim=True).clamp_min(1e-12)
            cos = d @ _AXES.T  # (C, 6)
            best = cos.argmax(0)
            for a in range(6):
                if cos[best[a], a] >= math.cos(math.radians(25)):
                    out[(k, a)] = int(cand[best[a]])
    return out


def shared_joint_markers(source_rig, target_rig, *, directions: bool = True,
                         joints: Optional[Sequence[str]] = None) -> torch.Tensor:
    """Marker pairs from the joints two rigs name alike, in their bind poses.

    For each shared joint: the vertex nearest to the joint on each mesh; with ``directions``, also, on
    each mesh, among the vertices nearest to that joint (of the shared joints), the one whose direction
    from the joint lies closest to each of the six axis directions ``+-x, +-y, +-z`` (within 25
    degrees; a direction found on one mesh only is dropped). Both skeletons must share axes (y up,
    the same facing), as rigs of one family (Quaternius's, Mixamo's) do. A vertex picked twice on
    either side is kept for its first pair only.

    Args:
        source_rig, target_rig: rigged models.
        directions: add the six directional markers per joint (more markers, better-posed
            correspondence on limbs, where the nearest vertex's side is arbitrary).
        joints: restrict to these joint names (None: every shared name).

    Returns:
        ``(M, 2)`` int64 (source vertex, target vertex).

    Raises:
        InputError: fewer than 3 shared joints (name them and say how to give markers instead).
    """
    names = [n for n in target_rig.joint_names if n in set(source_rig.joint_names)]
    if joints is not None:
        unknown = [n for n in joints if n not in names]
        if unknown:
            raise InputError(f"joints: {unknown[0]!r} is not a joint of both rigs (shared: {', '.join(names[:8])}"
                             f"{'...' if len(names) > 8 else ''})")
        names = [n for n in names if n in set(joints)]
    if len(names) < 3:
        raise InputError(f"markers: the rigs share {len(names)} joint names ({', '.join(names) or 'none'}); "
                         f"automatic markers need at least 3: give marker pairs (markers.file or markers.pairs)")
    sv, sj = bind_pose(source_rig)
    tv, tj = bind_pose(target_rig)
    ms = _joint_markers(sv, sj[[source_rig.joint_names.index(n) for n in names]], directions)
    mt = _joint_markers(tv, tj[[target_rig.joint_names.index(n) for n in names]], directions)
    pairs, used_s, used_t = [], set(), set()
    for key, s in ms.items():
        t = mt.get(key)
        if t is None or s in used_s or t in used_t:
            continue
        used_s.add(s)
        used_t.add(t)
        pairs.append((s, t))
    return torch.tensor(pairs, dtype=torch.int64).reshape(-1, 2)
