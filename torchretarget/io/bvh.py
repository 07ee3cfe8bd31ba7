"""BVH motion capture files: the HIERARCHY (joints, offsets, channels, end sites) and the MOTION block.

Our own reader rather than a registry package (docs/mocap.md, "BVH files", says why): ``bvhio`` pins
its geometry libraries to exact versions and walks joint objects frame by frame, ``pybvh`` refuses
position channels below the root and rounds the frame time, ``bvh`` (2017) has no kinematics.

Conventions: offsets and positions are in the file's units, in the file's axes (no up axis is
assumed; ``mocap.mapping`` finds it from the skeleton). Rotation channels are degrees; a joint's
local rotation is the product of its per-axis rotations in channel order (``Zrotation Xrotation
Yrotation`` gives ``Rz @ Rx @ Ry``), acting on column vectors. A joint's local translation is its
OFFSET, each position channel replacing its axis (MotionBuilder's six-channel files repeat the
offsets there; for the usual root, whose offset is zero, replacing and adding agree).
"""
from __future__ import annotations

import dataclasses
import functools
import math
import pathlib
from typing import List, Tuple

import numpy as np

from ..core.errors import InputError
from .files import read_text

__all__ = ["BVHMotion", "load_bvh", "CHANNEL_NAMES"]

CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")


@dataclasses.dataclass(frozen=True, eq=False)
class BVHMotion:
    """A BVH file as read: the skeleton in file order (end sites included) and the motion as written.

    ``names``: joints in file order, end sites named ``"<parent>_end"`` (made unique);
    ``parents`` ``(J,)`` int64, -1 for the root; ``offsets`` ``(J, 3)`` float64, file units;
    ``channels``: per joint as in the file, ``()`` for end sites; ``is_end_site`` ``(J,)`` bool;
    ``motion`` ``(F, C)`` float64, the MOTION block's values, ``C`` the channels of all joints in
    file order; ``frame_time`` seconds per frame, as written.
    """

    path: pathlib.Path
    names: Tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: Tuple[Tuple[str, ...], ...]
    is_end_site: np.ndarray
    motion: np.ndarray
    frame_time: float

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    @property
    def num_frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def num_joints(self) -> int:
        """Joints with channels (ROOT and JOINT entries), end sites not counted."""
        return int((~self.is_end_site).sum())

    def index(self, name: str) -> int:
        """The position of joint ``name`` in :attr:`names` (InputError naming the file if absent)."""
        try:
            return self.names.index(name)
        except ValueError:
            raise InputError(f"{self.path}: no joint {name!r} (joints: {', '.join(self.names)})") from None

    def rest_positions(self) -> np.ndarray:
        """``(J, 3)`` float64: where the joints are with every rotation zero, from the offsets alone."""
        pos = np.zeros_like(self.offsets)
        for j, p in enumerate(self.parents):
            pos[j] = self.offsets[j] if p < 0 else pos[p] + self.offsets[j]
        return pos

    @functools.cached_property
    def _layout(self):
        """Where each channel goes: position channels as (joints, axes, columns); rotation channels
        as slots, slot k holding the k-th rotation channel of every joint that has k + 1 or more."""
        pos: List[Tuple[int, int, int]] = []
        slots: List[List[Tuple[int, int, int]]] = []
        col = 0
        for j, chans in enumerate(self.channels):
            k = 0
            for name in chans:
                if name.endswith("position"):
                    pos.append((j, "XYZ".index(name[0]), col))
                else:
                    if k == len(slots):
                        slots.append([])
                    slots[k].append((j, "XYZ".index(name[0]), col))
                    k += 1
                col += 1
        as_arrays = lambda rows: tuple(np.array(c, dtype=np.int64) for c in zip(*rows)) if rows else None  # noqa: E731
        return as_arrays(pos), [as_arrays(slot) for slot in slots]

    def local_transforms(self, frames=None) -> Tuple[np.ndarray, np.ndarray]:
        """``(F, J, 3, 3)`` local rotations and ``(F, J, 3)`` local translations of the chosen frames."""
        values = self.motion[_frame_index(frames, self.num_frames, self.path)]
        n = values.shape[0]
        rot = np.broadcast_to(np.eye(3), (n, len(self.names), 3, 3)).copy()
        trans = np.broadcast_to(self.offsets, (n, len(self.names), 3)).copy()
        pos, slots = self._layout
        if pos is not None:
            trans[:, pos[0], pos[1]] = values[:, pos[2]]
        for k, (joints, axes, cols) in enumerate(slots):  # channel order: the k-th rotation multiplies on the right
            turn = _axis_rotation(axes, np.deg2rad(values[:, cols]))
            rot[:, joints] = turn if k == 0 else rot[:, joints] @ turn
        return rot, trans

    def world_positions(self, frames=None) -> np.ndarray:
        """``(F, J, 3)`` float64, file units: every joint's position in each chosen frame.

        ``frames``: None (all), an int, a slice, or a sequence of frame indices. Vectorised over
        frames; one pass over the joints (parents come before children in a BVH file).
        """
        rot, trans = self.local_transforms(frames)
        world_rot = np.empty_like(rot)
        world_pos = np.empty_like(trans)
        has_children = np.zeros(len(self.names), dtype=bool)
        has_children[self.parents[self.parents >= 0]] = True
        for j, p in enumerate(self.parents):
            if p < 0:
                world_rot[:, j], world_pos[:, j] = rot[:, j], trans[:, j]
                continue
            world_pos[:, j] = world_pos[:, p] + (world_rot[:, p] @ trans[:, j, :, None])[..., 0]
            if has_children[j]:  # a leaf's orientation moves nothing
                world_rot[:, j] = world_rot[:, p] @ rot[:, j]
        return world_pos


def _axis_rotation(axes: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """``(F, M)`` radians about the ``(M,)`` axes (0, 1, 2 for x, y, z) -> ``(F, M, 3, 3)``."""
    c, s = np.cos(angle), np.sin(angle)
    m = np.zeros(angle.shape + (3, 3))
    idx = np.arange(axes.shape[0])
    i, k = (axes + 1) % 3, (axes + 2) % 3   # x: (y, z), y: (z, x), z: (x, y)
    m[:, idx, axes, axes] = 1.0
    m[:, idx, i, i] = c
    m[:, idx, k, k] = c
    m[:, idx, i, k] = -s
    m[:, idx, k, i] = s
    return m


def _frame_index(frames, num_frames: int, path) -> np.ndarray:
    if frames is None:
        return np.arange(num_frames)
    if isinstance(frames, slice):
        return np.arange(num_frames)[frames]
    idx = np.atleast_1d(np.asarray(frames))
    if idx.dtype.kind not in "iu" or idx.ndim != 1:
        raise InputError(f"{path}: frames: expected None, an int, a slice or a 1-D sequence of ints, got {frames!r}")
    if idx.size and (idx.min() < -num_frames or idx.max() >= num_frames):
        raise InputError(f"{path}: frames: expected indices in [0, {num_frames}), got {idx.min()}..{idx.max()}")
    return idx % max(num_frames, 1)


class _Lines:
    """The file's non-blank lines as (line number, tokens), consumed front to back."""

    def __init__(self, path: pathlib.Path, text: str):
        self.path = path
        self.rows: List[Tuple[int, List[str]]] = [(i + 1, line.split()) for i, line in enumerate(text.splitlines())]
        self.rows = [(n, toks) for n, toks in self.rows if toks]
        self.pos = 0
        self.last_line = self.rows[-1][0] if self.rows else 1

    def next(self, expected: str) -> Tuple[int, List[str]]:
        if self.pos >= len(self.rows):
            raise InputError(f"{self.path}: line {self.last_line}: the file ends early (truncated?): expected "
                             f"{expected}, got the end of the file")
        row = self.rows[self.pos]
        self.pos += 1
        return row

    def fail(self, line: int, expected: str, got) -> InputError:
        got = " ".join(got) if isinstance(got, list) else got
        return InputError(f"{self.path}: line {line}: expected {expected}, got {got!r}")


def _number(lines: _Lines, line: int, token: str, what: str) -> float:
    try:
        value = float(token)
    except ValueError:
        raise lines.fail(line, f"a number for {what}", token) from None
    if not math.isfinite(value):
        raise lines.fail(line, f"a finite number for {what}", token)
    return value


def load_bvh(path) -> BVHMotion:
    """Read a BVH file: HIERARCHY (ROOT, JOINT, End Site, OFFSET, CHANNELS) and MOTION.

    Any channel order, 3 or 6 (or any number of the six) channels per joint, position channels on
    any joint, CRLF or LF line ends, tabs or spaces. One ROOT per file.

    Raises:
        InputError: the file is missing or unreadable, or its text is not a BVH file as written
            (truncated, a wrong or missing keyword, an unknown channel name, a CHANNELS count that
            does not match its names, a motion line with the wrong number of values, a missing
            Frame Time, fewer or more frames than ``Frames:`` says), naming the file and the line,
            what was expected and what came.
    """
    path = pathlib.Path(path)
    lines = _Lines(path, read_text(path, "BVH file"))

    n, toks = lines.next("HIERARCHY")
    if toks != ["HIERARCHY"]:
        raise lines.fail(n, "'HIERARCHY' on the first line", toks)
    n, toks = lines.next("ROOT <name>")
    if toks[0] != "ROOT" or len(toks) < 2:
        raise lines.fail(n, "'ROOT <name>'", toks)

    names: List[str] = []
    parents: List[int] = []
    offsets: List[Tuple[float, float, float]] = []
    channels: List[Tuple[str, ...]] = []
    ends: List[bool] = []
    # Each open block: (joint index, is it an end site). A joint's OFFSET and CHANNELS come first.
    stack: List[Tuple[int, bool]] = []

    def open_joint(name: str, end: bool, line: int) -> None:
        parent = stack[-1][0] if stack else -1
        names.append(name)
        parents.append(parent)
        ends.append(end)
        m, t = lines.next("'{'")
        if t != ["{"]:
            raise lines.fail(m, f"'{{' opening {name!r}", t)
        m, t = lines.next("OFFSET x y z")
        if t[0] != "OFFSET" or len(t) != 4:
            raise lines.fail(m, f"'OFFSET x y z' for {name!r}", t)
        offsets.append(tuple(_number(lines, m, v, f"the OFFSET of {name!r}") for v in t[1:]))
        if end:
            channels.append(())
        else:
            m, t = lines.next("CHANNELS n ...")
            if t[0] != "CHANNELS" or len(t) < 2:
                raise lines.fail(m, f"'CHANNELS n name...' for {name!r}", t)
            try:
                count = int(t[1])
            except ValueError:
                raise lines.fail(m, f"a channel count for {name!r}", t[1]) from None
            chans = tuple(t[2:])
            if count != len(chans):
                raise lines.fail(m, f"{count} channel names for {name!r} (CHANNELS {count})", f"{len(chans)}: {' '.join(chans)}")
            for c in chans:
                if c not in CHANNEL_NAMES:
                    raise lines.fail(m, f"a channel name of {name!r} among {', '.join(CHANNEL_NAMES)}", c)
            if len(set(chans)) != len(chans):
                raise lines.fail(m, f"each channel of {name!r} once", " ".join(chans))
            channels.append(chans)
        stack.append((len(names) - 1, end))

    open_joint(" ".join(toks[1:]), False, n)
    while stack:
        n, toks = lines.next("JOINT, End Site or '}'")
        if toks[0] == "}":
            stack.pop()
        elif stack[-1][1]:
            raise lines.fail(n, f"'}}' closing the end site of {names[parents[stack[-1][0]]]!r}", toks)
        elif toks[0] == "JOINT" and len(toks) >= 2:
            open_joint(" ".join(toks[1:]), False, n)
        elif toks[:2] == ["End", "Site"] and len(toks) == 2:
            parent = names[stack[-1][0]]
            name, k = f"{parent}_end", 2
            while name in names:
                name, k = f"{parent}_end{k}", k + 1
            open_joint(name, True, n)
        elif toks[0] == "ROOT":
            raise lines.fail(n, "one ROOT per file (this reader takes a single skeleton)", toks)
        else:
            raise lines.fail(n, f"'JOINT <name>', 'End Site' or '}}' inside {names[stack[-1][0]]!r}", toks)
    # End-site names may collide with a later joint literally named "<parent>_end": keep names unique.
    if len(set(names)) != len(names):
        dup = sorted({x for x in names if names.count(x) > 1})
        raise InputError(f"{path}: joint names must be unique, got {', '.join(dup)} more than once")

    n, toks = lines.next("MOTION")
    if toks != ["MOTION"]:
        raise lines.fail(n, "'MOTION' after the hierarchy", toks)
    n, toks = lines.next("Frames: <count>")
    if toks[0] != "Frames:" or len(toks) != 2 or not toks[1].isdigit():
        raise lines.fail(n, "'Frames: <count>'", toks)
    num_frames = int(toks[1])
    n, toks = lines.next("Frame Time: <seconds>")
    if toks[:2] != ["Frame", "Time:"] or len(toks) != 3:
        raise lines.fail(n, "'Frame Time: <seconds>'", toks)
    frame_time = _number(lines, n, toks[2], "Frame Time")
    if frame_time <= 0:
        raise lines.fail(n, "a positive Frame Time (seconds per frame)", toks[2])

    width = sum(len(c) for c in channels)
    rows = lines.rows[lines.pos:]
    for k, (m, t) in enumerate(rows):
        if k >= num_frames:
            raise lines.fail(m, f"{num_frames} motion lines (Frames: {num_frames}), then the end of the file",
                             f"more: {' '.join(t[:6])}...")
        if len(t) != width:
            raise lines.fail(m, f"{width} values on motion line {k + 1} (the hierarchy's channels)", f"{len(t)} values")
    if len(rows) < num_frames:
        raise InputError(f"{path}: line {lines.last_line}: the file ends early (truncated?): expected {num_frames} "
                         f"motion lines (Frames: {num_frames}), got {len(rows)}")
    try:
        motion = np.array([v for _, t in rows for v in t], dtype=np.float64).reshape(num_frames, width)
    except ValueError:
        for m, t in rows:
            for v in t:
                _number(lines, m, v, "a motion value")
        raise
    if not np.isfinite(motion).all():
        bad = int(np.argwhere(~np.isfinite(motion))[0, 0])
        raise lines.fail(rows[bad][0], "finite motion values", "nan or inf")

    return BVHMotion(path=path, names=tuple(names), parents=np.asarray(parents, dtype=np.int64),
                     offsets=np.asarray(offsets, dtype=np.float64).reshape(-1, 3), channels=tuple(channels),
                     is_end_site=np.asarray(ends, dtype=bool), motion=motion, frame_time=frame_time)
