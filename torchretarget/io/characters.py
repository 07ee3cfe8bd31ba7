"""Drawn characters in the AnimatedDrawings layout: ``texture.png``, ``mask.png``, ``char_cfg.yaml``.

The folders of Meta's AnimatedDrawings (and ``../shared/data/characters/animated-drawings``) hold a
character's picture, its mask, and its joints (``skeleton``: ``name``, ``loc`` [x, y] in pixels of
the picture, ``parent``). The joints make ready key-points for a 2D retargeting target.
"""
from __future__ import annotations

import math
import pathlib
from typing import Dict, NamedTuple, Optional, Tuple

from ..core.errors import InputError
from ..core.skeleton import skeleton_order

__all__ = ["DrawnCharacter", "read_animated_drawing"]


class DrawnCharacter(NamedTuple):
    """``image`` and ``mask``: the files; ``joints``: name -> (x, y), pixels, x right, y down, file order;
    ``parents``: name -> the parent joint's name (None for the root), the skeleton's bones."""

    image: pathlib.Path
    mask: pathlib.Path
    joints: Dict[str, Tuple[float, float]]
    parents: Dict[str, Optional[str]] = {}


def read_animated_drawing(folder) -> DrawnCharacter:
    """Read an AnimatedDrawings character folder.

    Joints that share a location (the ``root`` sits on the ``hip``) are all kept, by name.

    Raises:
        InputError: the folder or one of its three files is missing, ``char_cfg.yaml`` is not
            YAML, or a joint lacks a name or a ``loc`` of two finite numbers (naming file and joint).
    """
    import yaml

    folder = pathlib.Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: no such character folder (expected texture.png, mask.png, char_cfg.yaml)")
    files = {name: folder / name for name in ("texture.png", "mask.png", "char_cfg.yaml")}
    for path in files.values():
        if not path.is_file():
            raise InputError(f"{path}: missing (an AnimatedDrawings character folder has texture.png, mask.png "
                             "and char_cfg.yaml)")
    cfg_path = files["char_cfg.yaml"]
    try:
        cfg = yaml.safe_load(cfg_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise InputError(f"{cfg_path}: cannot read it: {exc}") from None
    skeleton = cfg.get("skeleton") if isinstance(cfg, dict) else None
    if not isinstance(skeleton, list) or not skeleton:
        raise InputError(f"{cfg_path}: skeleton: expected a list of joints {{name, loc: [x, y]}}, got "
                         f"{type(skeleton).__name__}")
    joints: Dict[str, Tuple[float, float]] = {}
    parents: Dict[str, Optional[str]] = {}
    for i, joint in enumerate(skeleton):
        name = joint.get("name") if isinstance(joint, dict) else None
        loc = joint.get("loc") if isinstance(joint, dict) else None
        ok = (isinstance(loc, (list, tuple)) and len(loc) == 2
              and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in loc))
        if not isinstance(name, str) or not name or not ok:
            raise InputError(f"{cfg_path}: skeleton[{i}]: expected {{name, loc: [x, y]}}, got {joint!r}")
        joints[name] = (float(loc[0]), float(loc[1]))
        parent = joint.get("parent")
        if parent is not None and not isinstance(parent, str):
            raise InputError(f"{cfg_path}: skeleton[{i}] ({name}): parent: expected a joint name or null, got {parent!r}")
        parents[name] = parent
    skeleton_order(parents, f"{cfg_path}: skeleton")
    return DrawnCharacter(files["texture.png"], files["mask.png"], joints, parents)
