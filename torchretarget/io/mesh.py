"""Triangle meshes on disk: OBJ, PLY and OFF in, OBJ out.

Meshes are ``vertices (V, 3)`` float32 and ``faces (T, 3)`` int64 tensors. Files are read with
trimesh and ``process=False``, so the vertex order of the file is kept and nothing is merged: pose
files of one character stay aligned vertex for vertex.
"""
from __future__ import annotations

import glob as _glob
import pathlib
import re
from typing import Iterable, Sequence, Union

import numpy as np
import torch

from ..core.checks import as_tensor, check_finite, check_shape
from ..core.errors import InputError
from .files import atomic_path

PathLike = Union[str, pathlib.Path]
MESH_SUFFIXES = (".obj", ".ply", ".off")


def load_mesh(path: PathLike) -> tuple[torch.Tensor, torch.Tensor]:
    """Read a triangle mesh, keeping the file's vertex order.

    Args:
        path: an ``.obj``, ``.ply`` or ``.off`` file.

    Returns:
        ``vertices (V, 3)`` float32 in the file's units and ``faces (T, 3)`` int64, 0-based.

    Raises:
        InputError: the file is missing, unreadable, empty, holds non-triangle faces or faces that
            index missing vertices.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise InputError(f"{path}: mesh file not found")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise InputError(f"{path}: expected a mesh file ending in {', '.join(MESH_SUFFIXES)}, got {path.suffix!r}")
    import trimesh  # imported here so that `import torchretarget.io.mesh` stays cheap

    try:
        # skip_materials: pose files often name .mtl files that are not shipped with them
        kwargs = {"skip_materials": True} if path.suffix.lower() == ".obj" else {}
        mesh = trimesh.load(str(path), process=False, maintain_order=True, force="mesh", **kwargs)
    except Exception as exc:  # trimesh raises many types for broken files
        raise InputError(f"{path}: cannot read mesh ({type(exc).__name__}: {exc})") from None
    vertices = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64)
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))))
    if vertices.ndim != 2 or vertices.shape[0] == 0 or vertices.shape[1] != 3:
        raise InputError(f"{path}: expected vertices (V,3) with V > 0, got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[0] == 0:
        raise InputError(f"{path}: expected triangle faces, found none")
    if faces.shape[1] != 3:
        raise InputError(f"{path}: expected triangle faces (T,3), got faces with {faces.shape[1]} corners")
    if faces.min() < 0 or faces.max() >= vertices.shape[0]:
        raise InputError(f"{path}: faces index vertices {faces.min()}..{faces.max()}, "
                         f"expected 0..{vertices.shape[0] - 1}")
    if not np.isfinite(vertices).all():
        raise InputError(f"{path}: vertices contain NaN or infinite values")
    return torch.from_numpy(vertices.astype(np.float32)), torch.from_numpy(faces.astype(np.int64))


def _natural_key(path: pathlib.Path):
    # (kind, value) pairs so that numbers and words never compare with each other
    return [(0, int(tok), "") if tok.isdigit() else (1, 0, tok.lower()) for tok in re.split(r"(\d+)", path.name)]


def resolve_mesh_paths(paths_or_glob: Union[PathLike, Sequence[PathLike]]) -> list[pathlib.Path]:
    """Turn a folder, a glob pattern or a list of files into a naturally sorted list of mesh files.

    A folder yields its mesh files (``.obj``/``.ply``/``.off``) in natural order (``pose-2`` before
    ``pose-10``); a glob is expanded and sorted the same way; a list is kept in the order given.

    Raises:
        InputError: nothing matches, or a listed file is missing.
    """
    if isinstance(paths_or_glob, (str, pathlib.Path)):
        p = pathlib.Path(paths_or_glob)
        if p.is_dir():
            found = [q for q in p.iterdir() if q.is_file() and q.suffix.lower() in MESH_SUFFIXES]
            if not found:
                raise InputError(f"{p}: folder holds no mesh files ({', '.join(MESH_SUFFIXES)})")
            return sorted(found, key=_natural_key)
        if p.is_file():
            return [p]
        found = [pathlib.Path(q) for q in _glob.glob(str(p))]
        found = [q for q in found if q.is_file()]
        if not found:
            raise InputError(f"{p}: no mesh file matches this path or pattern")
        return sorted(found, key=_natural_key)
    paths = [pathlib.Path(q) for q in paths_or_glob]
    if not paths:
        raise InputError("mesh sequence: expected at least one file, got an empty list")
    for q in paths:
        if not q.is_file():
            raise InputError(f"{q}: mesh file not found")
    return paths


def load_mesh_sequence(paths_or_glob: Union[PathLike, Iterable[PathLike]]) -> tuple[torch.Tensor, torch.Tensor]:
    """Read the poses of one character, all with the same topology.

    Args:
        paths_or_glob: a folder, a glob pattern (``"poses/horse-*.obj"``) or a list of files.
            Folders and globs are sorted naturally; lists keep their order.

    Returns:
        ``vertices (F, V, 3)`` float32 and the shared ``faces (T, 3)`` int64.

    Raises:
        InputError: a file is unreadable, or its vertex count or faces differ from the first file's
            (the message names the first differing file).
    """
    paths = resolve_mesh_paths(paths_or_glob if isinstance(paths_or_glob, (str, pathlib.Path))
                               else list(paths_or_glob))
    first_v, faces = load_mesh(paths[0])
    frames = [first_v]
    for p in paths[1:]:
        v, f = load_mesh(p)
        if v.shape != first_v.shape:
            raise InputError(f"{p}: expected {first_v.shape[0]} vertices like {paths[0].name}, got {v.shape[0]}")
        if f.shape != faces.shape or not torch.equal(f, faces):
            raise InputError(f"{p}: faces differ from those of {paths[0].name}; a sequence needs one topology")
        frames.append(v)
    return torch.stack(frames), faces


def write_obj(path: PathLike, vertices, faces) -> pathlib.Path:
    """Write a triangle mesh as a Wavefront OBJ, atomically.

    Args:
        path: the output file.
        vertices: ``(V, 3)`` positions.
        faces: ``(T, 3)`` 0-based vertex indices (written 1-based, as OBJ wants).

    Returns:
        The path written.
    """
    vertices = as_tensor(vertices, "vertices")
    faces = as_tensor(faces, "faces")
    nv = check_shape(vertices, "vertices", ("V", 3))["V"]
    check_shape(faces, "faces", ("T", 3))
    check_finite(vertices, "vertices")
    if faces.numel() and (int(faces.min()) < 0 or int(faces.max()) >= nv):
        raise InputError(f"faces: expected indices in 0..{nv - 1}, got {int(faces.min())}..{int(faces.max())}")
    v = vertices.detach().cpu().double().numpy()
    f = faces.detach().cpu().numpy().astype(np.int64) + 1
    lines = ["# written by torchretarget"]
    # one formatted block per array is much faster than a Python loop over 20k vertices
    lines.append("\n".join("v %.8g %.8g %.8g" % tuple(row) for row in v))
    lines.append("\n".join("f %d %d %d" % tuple(row) for row in f))
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n", encoding="ascii")
    return pathlib.Path(path)
