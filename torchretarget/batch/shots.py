"""The shots of a batch: every config (globs expanded here) x every ``--grid`` combination.

A shot is one ``torchretarget run``: its config file, the batch's ``--set`` overrides, then its grid
values (as more ``--set`` overrides), and a stable, readable folder name from the config's stem and
the grid values (``walk``, ``walk-recovery.wu=10-run.seed=2``).
"""
from __future__ import annotations

import dataclasses
import glob
import itertools
import pathlib
import re
from typing import Dict, List, Sequence, Tuple

from ..config.loader import parse_override
from ..core.errors import ConfigError

# characters kept in a shot's folder name; any other becomes "_"
_UNSAFE = re.compile(r"[^A-Za-z0-9._+=-]")


@dataclasses.dataclass(frozen=True)
class Shot:
    """One run of a batch.

    Attributes:
        name: its folder's name under the batch's ``--out``.
        config: the config file.
        grid: grid key -> value text, in the order the ``--grid`` options came.
        overrides: every ``KEY=VALUE`` applied to the config: the batch's ``--set``, then the grid's.
    """
    name: str
    config: pathlib.Path
    grid: Tuple[Tuple[str, str], ...] = ()
    overrides: Tuple[str, ...] = ()


def _split_values(text: str) -> List[str]:
    """``"1,[2,3],'a,b'"`` -> ``["1", "[2,3]", "'a,b'"]``: commas inside brackets or quotes stay."""
    out, depth, quote, start = [], 0, None, 0
    for i, ch in enumerate(text):
        if quote:
            quote = None if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append(text[start:i])
            start = i + 1
    out.append(text[start:])
    return [v.strip() for v in out]


def parse_grid(text: str) -> Tuple[str, List[str]]:
    """``"recovery.wu=10,100"`` -> ``("recovery.wu", ["10", "100"])``; each value is read as YAML like a ``--set``.

    Raises:
        ConfigError: no ``=``, no key, no value, an empty value between commas, a value that is not YAML.
    """
    key, eq, raw = text.partition("=")
    key = key.strip()
    if not eq or not key or not raw.strip():
        raise ConfigError(f"--grid {text!r}: expected KEY=V1,V2,... (e.g. recovery.wu=10,100), got "
                          f"{'no values' if key else 'no key'}")
    values = _split_values(raw)
    if any(not v for v in values):
        raise ConfigError(f"--grid {key}: expected comma-separated values, got an empty one in {raw!r}")
    if len(set(values)) != len(values):
        raise ConfigError(f"--grid {key}: expected distinct values, got {raw!r}")
    for v in values:
        parse_override(f"{key}={v}")  # the key's form and the value's YAML, with --set's messages
    return key, values


def expand_configs(patterns: Sequence[str]) -> List[pathlib.Path]:
    """Config files named by ``patterns`` (paths or globs, expanded here in sorted order so that quoting works
    the same on every shell; ``**`` recurses), each once, in the order given.

    Raises:
        ConfigError: a glob matching no file, or no pattern at all.
    """
    if not patterns:
        raise ConfigError("batch: expected at least one CONFIG or glob, got none")
    out, seen = [], set()
    for pattern in patterns:
        if glob.has_magic(pattern):
            found = sorted(p for p in glob.glob(pattern, recursive=True) if pathlib.Path(p).is_file())
            if not found:
                raise ConfigError(f"{pattern}: no config file matches this pattern")
        else:
            found = [pattern]  # a missing file is that shot's failure (see runner.plan), not the batch's
        for p in found:
            key = pathlib.Path(p).resolve()
            if key not in seen:
                seen.add(key)
                out.append(pathlib.Path(p))
    return out


def shot_name(config: pathlib.Path, grid: Sequence[Tuple[str, str]]) -> str:
    """``STEM`` then ``-KEY=VALUE`` per grid value (characters outside ``[A-Za-z0-9._+=-]`` become ``_``)."""
    return _UNSAFE.sub("_", "-".join([config.stem] + [f"{k}={v}" for k, v in grid]))


def expand_shots(patterns: Sequence[str], overrides: Sequence[str] = (), grids: Sequence[str] = ()) -> List[Shot]:
    """Every config x every combination of the grids (the last ``--grid`` varies fastest).

    Raises:
        ConfigError: a pattern matching nothing, a bad ``--grid``, a key gridded twice, or two shots with one
            folder name (two configs with the same stem: rename one or run them in two batches).
    """
    configs = expand_configs(patterns)
    parsed: Dict[str, List[str]] = {}
    for text in grids:
        key, values = parse_grid(text)
        if key in parsed:
            raise ConfigError(f"--grid {key}: expected each key once, got it twice")
        parsed[key] = values
    combos = list(itertools.product(*[[(k, v) for v in vs] for k, vs in parsed.items()]))
    shots, names = [], {}
    for config in configs:
        for combo in combos:
            name = shot_name(config, combo)
            if name in names:
                raise ConfigError(f"batch: {config} and {names[name]} both make the shot {name!r} (the folder name "
                                  "comes from the config's file name and the grid values): rename one of them")
            names[name] = config
            shots.append(Shot(name, config, tuple(combo), tuple(overrides) + tuple(f"{k}={v}" for k, v in combo)))
    return shots
