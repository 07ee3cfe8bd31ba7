"""Skeletons as parent tables: the one check (every parent a joint, no cycle, the roots wanted) and the
parents-first order every walk down a skeleton needs.

A table is ``{joint: parent or None}`` (names, or indices for :func:`index_order`); the messages name
``where`` (the argument, config key or file the table came from), what was expected and what came.
"""
from __future__ import annotations

from typing import Hashable, List, Mapping, Optional, Sequence

from .errors import InputError


def skeleton_order(parents: Mapping[Hashable, Optional[Hashable]], where: str = "parents", *,
                   names: Optional[Sequence[Hashable]] = None, one_root: bool = False,
                   what: str = "joint") -> List[Hashable]:
    """Check a parent table and return its joints parents first.

    The order is level by level (the roots, then their children, ...), each level in the order of
    ``names`` (default: the table's keys): the same skeleton always gives the same order.

    Args:
        parents: joint -> its parent joint, None for a root.
        where: what the message names (``"char_parents"``, ``"source.skeleton"``, a file path).
        names: the joints the table must cover exactly (one entry each, no other); default its keys.
        one_root: refuse several roots (a single tree).
        what: the word for a joint in messages (``"key-point"``).

    Raises:
        InputError: a joint of ``names`` without an entry, an entry that is not one of ``names``, a
            parent that is not a joint, no root (or, with ``one_root``, several), a cycle.
    """
    given = names is not None
    names = list(names) if given else list(parents)
    listed = ", ".join(map(str, names))
    if given:
        missing = [n for n in names if n not in parents]
        extra = [n for n in parents if n not in set(names)]
        if missing or extra:
            problem = (f"missing {', '.join(map(str, missing))}" if missing
                       else f"unknown {what}s {', '.join(map(str, extra))}")
            raise InputError(f"{where}: expected a parent (or None) for every {what} ({listed}); {problem}")
    known = set(names)
    unknown = [(n, parents[n]) for n in names if parents[n] is not None and parents[n] not in known]
    if unknown:
        n, p = unknown[0]
        raise InputError(f"{where}: {what} {n!r}: parent {p!r} is not a {what} ({listed}); "
                         f"unknown parents {', '.join(sorted({str(q) for _, q in unknown}))}")
    roots = [n for n in names if parents[n] is None]
    if not roots:
        raise InputError(f"{where}: expected a root (a {what} whose parent is None), got none: a cycle among "
                         f"{what}s {listed}")
    if one_root and len(roots) > 1:
        raise InputError(f"{where}: expected exactly one root (a {what} whose parent is None), got "
                         f"{len(roots)}: {', '.join(map(str, roots))}")
    order: List[Hashable] = []
    placed = set()
    while len(order) < len(names):
        ready = [n for n in names if n not in placed and (parents[n] is None or parents[n] in placed)]
        if not ready:
            left = [n for n in names if n not in placed]
            raise InputError(f"{where}: expected a tree of parents, got a cycle among {what}s "
                             f"{', '.join(map(str, left))}")
        order.extend(ready)
        placed.update(ready)
    return order


def index_order(parents: Sequence[int], where: str = "parents", *, one_root: bool = False,
                what: str = "joint") -> List[int]:
    """:func:`skeleton_order` of a table of parent indices (``parents[k]``; negative for a root)."""
    return skeleton_order({k: (int(p) if int(p) >= 0 else None) for k, p in enumerate(parents)}, where,
                          one_root=one_root, what=what)
