"""Skinned glTF 2.0 models in and out: meshes, node hierarchy, skins, morph targets, animations.

Reading uses pygltflib for the JSON and numpy for the accessors (byteStride, normalized integers,
sparse accessors, accessors without a bufferView). Buffers and images resolve inside the model's
folder (or from the GLB's binary chunk, or ``data:`` URIs); ``http(s)`` URIs and paths that escape
the folder are refused: nothing is downloaded.

Writing copies the model's JSON and buffers as they are, packs them into one GLB binary chunk and
appends a new animation (translation/rotation/scale channels of nodes, morph weights), so the
result opens in Blender and three.js like the original, with one more clip.

Convention: glTF's own: right-handed, y up, file units (usually metres); quaternions ``(x, y, z, w)``;
matrices column-major in the file, returned here as ordinary row-major ``(4, 4)`` numpy arrays
acting on column vectors.
"""
from __future__ import annotations

import base64
import json
import pathlib
import struct
import warnings
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Union

import numpy as np

from ..core.errors import InputError, OutputError, RetargetWarning
from .files import atomic_path

PathLike = Union[str, pathlib.Path]

_COMPONENT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_NCOMP = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_NORM_DIV = {np.int8: 127.0, np.uint8: 255.0, np.int16: 32767.0, np.uint16: 65535.0, np.uint32: 4294967295.0}


# ----------------------------------------------------------------------------------------------
# data model


@dataclass
class GltfPrimitive:
    """One triangle primitive of a mesh node.

    Attributes:
        positions: ``(N, 3)`` float64 vertex positions as stored (mesh-local).
        faces: ``(T, 3)`` int64 triangles (strips and fans converted; points and lines give none).
        joints: ``(N, K)`` int64 indices into the skin's joint list, or None when not skinned.
        weights: ``(N, K)`` float64 skin weights as stored (not normalised), or None.
        targets: ``(M, N, 3)`` float64 morph-target position deltas (``M`` may be 0).
    """

    positions: np.ndarray
    faces: np.ndarray
    joints: Optional[np.ndarray] = None
    weights: Optional[np.ndarray] = None
    targets: np.ndarray = None


@dataclass
class GltfMeshNode:
    """A node that instantiates a mesh: its primitives, skin, morph target names and weights."""

    node: int
    mesh: int
    skin: Optional[int]
    primitives: List[GltfPrimitive]
    target_names: List[str]
    default_weights: np.ndarray  # (M,)


@dataclass
class GltfSkin:
    joints: List[int]  # node indices
    inverse_bind: np.ndarray  # (J, 4, 4)


@dataclass
class GltfChannel:
    """One animated property: ``values`` is ``(K, C)``, or ``(K, 3, C)`` (in-tangent, value, out-tangent)
    for CUBICSPLINE."""

    node: int
    path: str  # "translation" | "rotation" | "scale" | "weights"
    times: np.ndarray
    values: np.ndarray
    interpolation: str


@dataclass
class GltfAnimation:
    name: str
    channels: List[GltfChannel]

    @property
    def start(self) -> float:
        return float(min(c.times[0] for c in self.channels)) if self.channels else 0.0

    @property
    def end(self) -> float:
        return float(max(c.times[-1] for c in self.channels)) if self.channels else 0.0


@dataclass
class GltfModel:
    """A glTF scene as arrays: node hierarchy with rest TRS, mesh nodes, skins and animations.

    Attributes:
        path: the file read.
        names: node names (unique: duplicates get ``#index`` appended).
        parents: ``(N,)`` int64 parent node index, -1 for roots.
        rest_translation, rest_rotation, rest_scale: ``(N, 3)``, ``(N, 4)`` (x, y, z, w), ``(N, 3)``
            static local transforms (a node ``matrix`` is decomposed).
        order: node indices of the default scene in depth-first order (parents before children).
        mesh_nodes: mesh-bearing nodes of the scene, in node-index order.
        skins, animations: as in the file.
    """

    path: pathlib.Path
    names: List[str]
    parents: np.ndarray
    rest_translation: np.ndarray
    rest_rotation: np.ndarray
    rest_scale: np.ndarray
    order: List[int]
    mesh_nodes: List[GltfMeshNode]
    skins: List[GltfSkin]
    animations: List[GltfAnimation] = field(default_factory=list)

    @property
    def joint_nodes(self) -> List[int]:
        """Nodes used as joints by any skin of the scene, in depth-first scene order."""
        used = {j for s in self.skins for j in s.joints}
        return [n for n in self.order if n in used]

    def animation_index(self, animation: Union[None, int, str]) -> int:
        """Resolve an animation given by index or name (None: the first)."""
        if not self.animations:
            raise InputError(f"{self.path}: the model has no animations")
        if animation is None:
            return 0
        if isinstance(animation, (int, np.integer)) and not isinstance(animation, bool):
            if not 0 <= animation < len(self.animations):
                raise InputError(f"{self.path}: animation index {animation} out of range 0..{len(self.animations) - 1}")
            return int(animation)
        names = [a.name for a in self.animations]
        if animation not in names:
            raise InputError(f"{self.path}: no animation named {animation!r}; the file has "
                             f"{', '.join(map(repr, names))}")
        return names.index(animation)


# ----------------------------------------------------------------------------------------------
# reading


def _resolve_inside(folder: pathlib.Path, uri: str, what: str, path: pathlib.Path) -> pathlib.Path:
    from urllib.parse import unquote
    low = uri.lower()
    if low.startswith(("http://", "https://", "ftp://")) or "://" in low:
        raise InputError(f"{path}: {what} uri {uri!r} is a URL; only files inside the model's folder are read")
    target = (folder / unquote(uri)).resolve()
    root = folder.resolve()
    if root != target and root not in target.parents:
        raise InputError(f"{path}: {what} uri {uri!r} points outside the model's folder {root}")
    if not target.is_file():
        raise InputError(f"{path}: {what} file {target} not found")
    return target


def _buffer_bytes(g, path: pathlib.Path) -> List[bytes]:
    out = []
    for i, buf in enumerate(g.buffers):
        uri = buf.uri
        if uri is None or uri == "":
            blob = g.binary_blob()
            if blob is None:
                raise InputError(f"{path}: buffers[{i}] has no uri and the file has no binary chunk")
            data = bytes(blob)
        elif uri.startswith("data:"):
            try:
                data = base64.b64decode(uri.split(",", 1)[1])
            except (IndexError, ValueError) as exc:
                raise InputError(f"{path}: buffers[{i}] has a broken data URI ({exc})") from None
        else:
            data = _resolve_inside(path.parent, uri, f"buffers[{i}]", path).read_bytes()
        if buf.byteLength is not None and len(data) < buf.byteLength:
            raise InputError(f"{path}: buffers[{i}] holds {len(data)} bytes, expected byteLength {buf.byteLength}")
        out.append(data)
    return out


def _view_array(g, buffers, view_index: int, offset: int, dtype, ncomp: int, count: int, where: str,
                path: pathlib.Path) -> np.ndarray:
    if view_index is None or not 0 <= view_index < len(g.bufferViews):
        raise InputError(f"{path}: {where}: bufferView {view_index} does not exist")
    view = g.bufferViews[view_index]
    if view.buffer is None or not 0 <= view.buffer < len(buffers):
        raise InputError(f"{path}: {where}: bufferViews[{view_index}].buffer {view.buffer} does not exist")
    data = buffers[view.buffer]
    item = np.dtype(dtype).itemsize * ncomp
    stride = view.byteStride or item
    start = (view.byteOffset or 0) + (offset or 0)
    need = start + (stride * (count - 1) + item if count else 0)
    end_view = (view.byteOffset or 0) + view.byteLength
    if count and (need > end_view or end_view > len(data)):
        raise InputError(f"{path}: {where}: reads bytes {start}..{need} beyond bufferViews[{view_index}] "
                         f"(ends at {min(end_view, len(data))})")
    if count == 0:
        return np.zeros((0, ncomp), dtype=dtype)
    if stride == item:
        arr = np.frombuffer(data, dtype=dtype, count=count * ncomp, offset=start).reshape(count, ncomp)
    else:
        raw = np.frombuffer(data, dtype=np.uint8, count=stride * (count - 1) + item, offset=start)
        rows = np.lib.stride_tricks.as_strided(raw, shape=(count, item), strides=(stride, 1))
        arr = np.ascontiguousarray(rows).view(dtype).reshape(count, ncomp)
    return arr


def read_accessor(g, buffers: Sequence[bytes], index: int, path: PathLike = "glTF") -> np.ndarray:
    """The data of accessor ``index`` as a numpy array ``(count, ncomp)``; float64 for float and
    normalized data, int64 otherwise (matrices come as ``(count, 4, 4)`` row-major)."""
    path = pathlib.Path(path)
    if index is None or not 0 <= index < len(g.accessors):
        raise InputError(f"{path}: accessor {index} does not exist ({len(g.accessors)} accessors)")
    acc = g.accessors[index]
    where = f"accessors[{index}]"
    dtype = _COMPONENT.get(acc.componentType)
    ncomp = _NCOMP.get(acc.type)
    if dtype is None or ncomp is None or acc.count is None or acc.count < 0:
        raise InputError(f"{path}: {where}: unsupported componentType {acc.componentType} or type {acc.type!r}")
    if acc.bufferView is not None:
        arr = _view_array(g, buffers, acc.bufferView, acc.byteOffset, dtype, ncomp, acc.count, where, path).copy()
    else:
        arr = np.zeros((acc.count, ncomp), dtype=dtype)
    if acc.sparse is not None and acc.sparse.count:
        sp = acc.sparse
        idt = _COMPONENT.get(sp.indices.componentType)
        if idt is None:
            raise InputError(f"{path}: {where}.sparse.indices: unsupported componentType {sp.indices.componentType}")
        idx = _view_array(g, buffers, sp.indices.bufferView, sp.indices.byteOffset, idt, 1, sp.count,
                          f"{where}.sparse.indices", path)[:, 0].astype(np.int64)
        vals = _view_array(g, buffers, sp.values.bufferView, sp.values.byteOffset, dtype, ncomp, sp.count,
                           f"{where}.sparse.values", path)
        if idx.size and (idx.min() < 0 or idx.max() >= acc.count):
            raise InputError(f"{path}: {where}.sparse.indices index {idx.max()} beyond count {acc.count}")
        arr[idx] = vals
    if dtype is np.float32:
        out = arr.astype(np.float64)
    elif acc.normalized:
        out = np.maximum(arr.astype(np.float64) / _NORM_DIV[dtype], -1.0)
    else:
        out = arr.astype(np.int64)
    if acc.type == "MAT4":
        out = out.reshape(-1, 4, 4).transpose(0, 2, 1)  # column-major in the file
    if out.dtype == np.float64 and not np.isfinite(out).all():
        raise InputError(f"{path}: {where} holds NaN or infinite values")
    return out


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """``(..., 4)`` quaternions ``(x, y, z, w)`` (normalised here) to ``(..., 3, 3)`` rotations."""
    q = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], -2)


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` rotations to unit quaternions ``(..., 4)`` ``(x, y, z, w)`` with ``w >= 0``."""
    m = np.asarray(m, dtype=np.float64)
    shape = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    tr = np.trace(m, axis1=1, axis2=2)
    cand = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], -1)
    best = cand.argmax(-1)
    q = np.zeros((m.shape[0], 4))
    for k in range(4):
        sel = best == k
        if not sel.any():
            continue
        r = m[sel]
        if k == 0:
            s = np.sqrt(np.maximum(1.0 + tr[sel], 1e-12)) * 2
            q[sel] = np.stack([(r[:, 2, 1] - r[:, 1, 2]) / s, (r[:, 0, 2] - r[:, 2, 0]) / s,
                               (r[:, 1, 0] - r[:, 0, 1]) / s, 0.25 * s], -1)
        else:
            i, j, l = [(0, 1, 2), (1, 2, 0), (2, 0, 1)][k - 1]
            s = np.sqrt(np.maximum(1.0 + r[:, i, i] - r[:, j, j] - r[:, l, l], 1e-12)) * 2
            v = np.zeros((r.shape[0], 4))
            v[:, i] = 0.25 * s
            v[:, j] = (r[:, j, i] + r[:, i, j]) / s
            v[:, l] = (r[:, l, i] + r[:, i, l]) / s
            v[:, 3] = (r[:, l, j] - r[:, j, l]) / s
            q[sel] = v
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    q[q[:, 3] < 0] *= -1
    return q.reshape(*shape, 4)


def trs_matrix(t: np.ndarray, q: np.ndarray, s: np.ndarray) -> np.ndarray:
    """``(..., 4, 4)`` matrices ``T @ R @ S`` from translations, quaternions (x, y, z, w) and scales."""
    m = np.zeros(t.shape[:-1] + (4, 4))
    m[..., :3, :3] = quat_to_matrix(q) * s[..., None, :]
    m[..., :3, 3] = t
    m[..., 3, 3] = 1.0
    return m


def _decompose(m: np.ndarray, where: str, path: pathlib.Path):
    t = m[:3, 3].copy()
    a = m[:3, :3]
    s = np.linalg.norm(a, axis=0)
    if np.any(s < 1e-12):
        raise InputError(f"{path}: {where}: matrix has a zero scale")
    r = a / s
    if np.linalg.det(r) < 0:
        s[0] = -s[0]
        r[:, 0] = -r[:, 0]
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-4):
        warnings.warn(f"{path}: {where}: matrix has shear; it is approximated by translation, rotation and scale",
                      RetargetWarning, stacklevel=3)
        u, _, vt = np.linalg.svd(r)
        r = u @ vt
    return t, matrix_to_quat(r), s


def _faces(g, buffers, prim, n_vertices: int, where: str, path: pathlib.Path) -> np.ndarray:
    mode = 4 if prim.mode is None else prim.mode
    if prim.indices is not None:
        idx = read_accessor(g, buffers, prim.indices, path)[:, 0]
    else:
        idx = np.arange(n_vertices, dtype=np.int64)
    if idx.size and (idx.min() < 0 or idx.max() >= n_vertices):
        raise InputError(f"{path}: {where}.indices index vertex {idx.max()}, the primitive has {n_vertices}")
    if mode == 4:
        return idx[: len(idx) // 3 * 3].reshape(-1, 3)
    if mode == 5:  # strip: alternate winding
        tri = [(idx[i], idx[i + 1], idx[i + 2]) if i % 2 == 0 else (idx[i + 1], idx[i], idx[i + 2])
               for i in range(len(idx) - 2)]
        return np.asarray(tri, dtype=np.int64).reshape(-1, 3)
    if mode == 6:  # fan
        return np.asarray([(idx[0], idx[i], idx[i + 1]) for i in range(1, len(idx) - 1)], dtype=np.int64).reshape(-1, 3)
    return np.zeros((0, 3), dtype=np.int64)


def _in_context(exc: InputError, path: pathlib.Path, where: str) -> InputError:
    """``exc`` (an accessor's error) with the channel or skin that reads the accessor named first."""
    msg = str(exc)
    prefix = f"{path}: "
    return InputError(f"{path}: {where}: {msg[len(prefix):] if msg.startswith(prefix) else msg}")


def load_gltf(path: PathLike) -> GltfModel:
    """Read a glTF 2.0 file (``.glb`` or ``.gltf``) into a :class:`GltfModel`.

    Args:
        path: the file. External buffers must lie inside its folder.

    Returns:
        The model: node hierarchy of the default scene, mesh nodes with their primitives (positions,
        triangles, JOINTS_0/WEIGHTS_0 of any integer type, morph-target deltas), skins with inverse
        bind matrices, and animations with their samplers.

    Raises:
        InputError: missing or unreadable file, URLs or paths outside the folder, accessors that read
            past their buffers, indices out of range, NaN values, unsupported samplers.

    Convention: glTF's: right-handed, y up, file units; quaternions ``(x, y, z, w)``.
    """
    import pygltflib

    path = pathlib.Path(path)
    if not path.is_file():
        raise InputError(f"{path}: glTF file not found")
    if path.suffix.lower() not in (".glb", ".gltf"):
        raise InputError(f"{path}: expected a .glb or .gltf file, got {path.suffix!r}")
    try:
        g = pygltflib.GLTF2().load(str(path))
    except Exception as exc:  # pygltflib raises many types on broken files
        raise InputError(f"{path}: cannot read glTF ({type(exc).__name__}: {exc})") from None
    if g is None:
        raise InputError(f"{path}: cannot read glTF (not a glTF 2.0 file)")
    buffers = _buffer_bytes(g, path)
    n = len(g.nodes)
    parents = np.full(n, -1, dtype=np.int64)
    for i, node in enumerate(g.nodes):
        for c in node.children or []:
            if not 0 <= c < n:
                raise InputError(f"{path}: nodes[{i}].children names node {c}, the file has {n} nodes")
            if parents[c] != -1:
                raise InputError(f"{path}: node {c} has two parents ({parents[c]} and {i})")
            parents[c] = i
    # unique names; skin joints keep their plain names (a mesh node often shares its joint's name)
    joint_set = {j for skin in g.skins for j in (skin.joints or [])}
    names = [""] * n
    seen: dict = {}
    for i in sorted(range(n), key=lambda k: (k not in joint_set, k)):
        name = g.nodes[i].name or f"node{i}"
        if name in seen:
            name = f"{name}#{i}"
        seen[name] = i
        names[i] = name
    t = np.zeros((n, 3))
    q = np.tile(np.array([0.0, 0.0, 0.0, 1.0]), (n, 1))
    s = np.ones((n, 3))
    for i, node in enumerate(g.nodes):
        if node.matrix is not None and list(node.matrix) != [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]:
            m = np.asarray(node.matrix, dtype=np.float64).reshape(4, 4).T
            t[i], q[i], s[i] = _decompose(m, f"nodes[{i}].matrix", path)
        else:
            if node.translation is not None:
                t[i] = node.translation
            if node.rotation is not None:
                q[i] = node.rotation
                q[i] /= max(np.linalg.norm(q[i]), 1e-12)
            if node.scale is not None:
                s[i] = node.scale
    for arr, what in ((t, "translation"), (q, "rotation"), (s, "scale")):
        if not np.isfinite(arr).all():
            bad = int(np.nonzero(~np.isfinite(arr).all(1))[0][0])
            raise InputError(f"{path}: nodes[{bad}] ({names[bad]}) has a non-finite {what}")
    # default scene, depth first
    if g.scenes:
        scene = g.scenes[g.scene if g.scene is not None else 0]
        roots = list(scene.nodes or [])
    else:
        roots = [i for i in range(n) if parents[i] == -1]
    order: List[int] = []
    stack = list(reversed(roots))
    while stack:
        i = stack.pop()
        order.append(i)
        stack.extend(reversed(g.nodes[i].children or []))
    in_scene = set(order)

    skins = []
    for k, skin in enumerate(g.skins):
        joints = list(skin.joints or [])
        if not joints or any(not 0 <= j < n for j in joints):
            raise InputError(f"{path}: skins[{k}].joints must name existing nodes, got {joints[:8]}")
        if skin.inverseBindMatrices is not None:
            try:
                ibm = read_accessor(g, buffers, skin.inverseBindMatrices, path)
            except InputError as exc:
                raise _in_context(exc, path, f"skins[{k}].inverseBindMatrices") from None
            if ibm.ndim != 3 or ibm.shape != (len(joints), 4, 4):
                raise InputError(f"{path}: skins[{k}].inverseBindMatrices (accessor {skin.inverseBindMatrices}): "
                                 f"expected {len(joints)} MAT4 (one per joint), got shape {ibm.shape}")
            det = np.abs(np.linalg.det(ibm[:, :3, :3]))
            size = np.abs(ibm[:, :3, :3]).max(axis=(1, 2))
            bad = np.nonzero(~(det > 1e-9 * np.maximum(size, 1e-30) ** 3))[0]
            if bad.size:
                j = int(bad[0])
                name = g.nodes[joints[j]].name or f"node{joints[j]}"
                raise InputError(f"{path}: skins[{k}].inverseBindMatrices (accessor {skin.inverseBindMatrices}) "
                                 f"[{j}] for joint {name!r} is singular (determinant {det[j]:.3g}); "
                                 "expected an invertible matrix")
        else:
            ibm = np.tile(np.eye(4), (len(joints), 1, 1))
        skins.append(GltfSkin(joints, ibm))

    mesh_nodes = []
    for i, node in enumerate(g.nodes):
        if node.mesh is None or i not in in_scene:
            continue
        if not 0 <= node.mesh < len(g.meshes):
            raise InputError(f"{path}: nodes[{i}].mesh {node.mesh} does not exist")
        skin = node.skin
        if skin is not None and not 0 <= skin < len(skins):
            raise InputError(f"{path}: nodes[{i}].skin {skin} does not exist")
        mesh = g.meshes[node.mesh]
        prims = []
        for p_i, prim in enumerate(mesh.primitives):
            where = f"meshes[{node.mesh}].primitives[{p_i}]"
            a = prim.attributes
            if a.POSITION is None:
                raise InputError(f"{path}: {where} has no POSITION attribute")
            pos = read_accessor(g, buffers, a.POSITION, path)
            if pos.shape[1] != 3:
                raise InputError(f"{path}: {where}.POSITION: expected VEC3, got {pos.shape[1]} components")
            faces = _faces(g, buffers, prim, len(pos), where, path)
            joints = weights = None
            if skin is not None:
                if a.JOINTS_0 is None or a.WEIGHTS_0 is None:
                    raise InputError(f"{path}: {where} of skinned node {names[i]!r} lacks JOINTS_0 or WEIGHTS_0")
                sets = [(a.JOINTS_0, a.WEIGHTS_0)]
                extra = getattr(a, "JOINTS_1", None), getattr(a, "WEIGHTS_1", None)
                if extra[0] is not None and extra[1] is not None:
                    sets.append(extra)
                js, ws = [], []
                for ja, wa in sets:
                    jj = read_accessor(g, buffers, ja, path)
                    ww = read_accessor(g, buffers, wa, path).astype(np.float64)
                    if jj.shape != (len(pos), 4) or ww.shape != (len(pos), 4):
                        raise InputError(f"{path}: {where}: JOINTS/WEIGHTS must be VEC4 with {len(pos)} entries, "
                                         f"got {jj.shape} and {ww.shape}")
                    js.append(jj)
                    ws.append(ww)
                joints, weights = np.concatenate(js, 1), np.concatenate(ws, 1)
                used = weights > 0
                if used.any() and (joints[used].min() < 0 or joints[used].max() >= len(skins[skin].joints)):
                    raise InputError(f"{path}: {where}.JOINTS_0 names joint {joints[used].max()}, skins[{skin}] "
                                     f"has {len(skins[skin].joints)} joints")
                joints = np.where(used, joints, 0)
                if np.any(weights < 0):
                    raise InputError(f"{path}: {where}.WEIGHTS_0 holds negative weights")
            targets = []
            for t_i, target in enumerate(prim.targets or []):
                acc = target.get("POSITION") if isinstance(target, dict) else getattr(target, "POSITION", None)
                if acc is None:
                    targets.append(np.zeros_like(pos))
                    continue
                d = read_accessor(g, buffers, acc, path)
                if d.shape != pos.shape:
                    raise InputError(f"{path}: {where}.targets[{t_i}].POSITION: expected {pos.shape}, got {d.shape}")
                targets.append(d)
            tarr = np.stack(targets) if targets else np.zeros((0,) + pos.shape)
            prims.append(GltfPrimitive(pos, faces, joints, weights, tarr))
        m_count = max((p.targets.shape[0] for p in prims), default=0)
        for p in prims:
            if p.targets.shape[0] != m_count:
                raise InputError(f"{path}: meshes[{node.mesh}]: primitives disagree on the number of morph targets")
        tnames = list((mesh.extras or {}).get("targetNames", [])) if isinstance(mesh.extras, dict) else []
        if len(tnames) != m_count:
            tnames = [f"target{k}" for k in range(m_count)]
        node_w = getattr(node, "weights", None)
        dw = np.asarray(node_w if node_w else (mesh.weights or [0.0] * m_count), dtype=np.float64)
        if dw.shape != (m_count,):
            dw = np.zeros(m_count)
        mesh_nodes.append(GltfMeshNode(i, node.mesh, skin, prims, tnames, dw))

    animations = []
    for a_i, anim in enumerate(g.animations):
        channels = []
        for c_i, ch in enumerate(anim.channels):
            where = f"animations[{a_i}].channels[{c_i}]"
            tgt = ch.target
            if tgt is None or tgt.node is None:
                continue  # targets an extension (KHR_animation_pointer...): not ours
            if not 0 <= tgt.node < n:
                raise InputError(f"{path}: {where}.target.node {tgt.node} does not exist")
            if not 0 <= ch.sampler < len(anim.samplers):
                raise InputError(f"{path}: {where}.sampler {ch.sampler} does not exist")
            smp = anim.samplers[ch.sampler]
            interp = smp.interpolation or "LINEAR"
            if interp not in ("LINEAR", "STEP", "CUBICSPLINE"):
                raise InputError(f"{path}: animations[{a_i}].samplers[{ch.sampler}]: unsupported interpolation "
                                 f"{interp!r}")
            node_name = g.nodes[tgt.node].name or f"node{tgt.node}"
            where = f"{where} ({node_name!r} {tgt.path}, samplers[{ch.sampler}])"
            try:
                times = read_accessor(g, buffers, smp.input, path)[:, 0].astype(np.float64)
                vals = read_accessor(g, buffers, smp.output, path).astype(np.float64)
            except InputError as exc:
                raise _in_context(exc, path, where) from None
            k = len(times)
            if k == 0:
                continue
            if np.any(np.diff(times) < 0):
                raise InputError(f"{path}: {where}: sampler input times are not increasing")
            if tgt.path == "weights":
                total = vals.size
                per = 3 * k if interp == "CUBICSPLINE" else k
                if total % per:
                    raise InputError(f"{path}: {where}: {total} weights do not divide into {k} keyframes")
                vals = vals.reshape(per, total // per)
            elif tgt.path not in ("translation", "rotation", "scale"):
                continue
            want = 3 * k if interp == "CUBICSPLINE" else k
            if vals.shape[0] != want:
                raise InputError(f"{path}: {where}: expected {want} output values for {k} keyframes "
                                 f"({interp}, input accessor {smp.input}), got {vals.shape[0]} in output accessor "
                                 f"{smp.output}")
            if interp == "CUBICSPLINE":
                vals = vals.reshape(k, 3, -1)
            channels.append(GltfChannel(tgt.node, tgt.path, times, vals, interp))
        animations.append(GltfAnimation(anim.name or f"animation{a_i}", channels))
    return GltfModel(path, names, parents, t, q, s, order, mesh_nodes, skins, animations)


# ----------------------------------------------------------------------------------------------
# animation sampling


def animation_times(model: GltfModel, animation: Union[None, int, str] = None, fps: float = 30.0) -> np.ndarray:
    """Frame times ``(F,)`` in seconds: from the animation's first key to its last, at ``fps``."""
    if not (isinstance(fps, (int, float)) and np.isfinite(fps) and fps > 0):
        raise InputError(f"fps: expected a positive number, got {fps!r}")
    anim = model.animations[model.animation_index(animation)]
    count = int(np.floor((anim.end - anim.start) * fps + 1e-6)) + 1
    return anim.start + np.arange(count) / fps


def _slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    dot = np.sum(q0 * q1, -1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)  # shortest path
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin = np.sin(theta)
    small = sin < 1e-6
    w0 = np.where(small, 1 - u, np.sin((1 - u) * theta) / np.where(small, 1, sin))
    w1 = np.where(small, u, np.sin(u * theta) / np.where(small, 1, sin))
    q = w0 * q0 + w1 * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def sample_channel(ch: GltfChannel, times: np.ndarray) -> np.ndarray:
    """Values ``(F, C)`` of a channel at ``times`` (clamped to its key range), per the glTF rules:
    STEP holds, LINEAR lerps (slerp for rotations), CUBICSPLINE is a Hermite spline with tangents
    scaled by the key interval; rotations are normalised."""
    t = np.clip(np.asarray(times, dtype=np.float64), ch.times[0], ch.times[-1])
    k = len(ch.times)
    cubic = ch.interpolation == "CUBICSPLINE"
    vals = ch.values[:, 1] if cubic else ch.values
    if k == 1:
        out = np.repeat(vals[:1], len(t), 0)
    else:
        i = np.clip(np.searchsorted(ch.times, t, side="right") - 1, 0, k - 2)
        t0, t1 = ch.times[i], ch.times[i + 1]
        dt = t1 - t0
        u = np.where(dt > 0, (t - t0) / np.where(dt > 0, dt, 1), 0.0)[:, None]
        if ch.interpolation == "STEP":
            out = np.where(u >= 1.0, vals[i + 1], vals[i])
        elif cubic:
            p0, p1 = vals[i], vals[i + 1]
            m0 = ch.values[i, 2] * dt[:, None]
            m1 = ch.values[i + 1, 0] * dt[:, None]
            u2, u3 = u * u, u * u * u
            out = (2 * u3 - 3 * u2 + 1) * p0 + (u3 - 2 * u2 + u) * m0 + (-2 * u3 + 3 * u2) * p1 + (u3 - u2) * m1
        elif ch.path == "rotation":
            out = _slerp(vals[i], vals[i + 1], u)
        else:
            out = (1 - u) * vals[i] + u * vals[i + 1]
    if ch.path == "rotation":
        out = out / np.maximum(np.linalg.norm(out, axis=-1, keepdims=True), 1e-12)
    return out


@dataclass
class AnimationPose:
    """Local node transforms over time: ``translation (F, N, 3)``, ``rotation (F, N, 4)`` (x, y, z, w),
    ``scale (F, N, 3)``, and morph ``weights`` per mesh node index ``(F, M)``."""

    times: np.ndarray
    translation: np.ndarray
    rotation: np.ndarray
    scale: np.ndarray
    weights: Dict[int, np.ndarray]
    animated: Dict[str, set]  # path -> nodes it animates


def sample_pose(model: GltfModel, animation: Union[None, int, str] = None, times=None, fps: float = 30.0
                ) -> AnimationPose:
    """Evaluate an animation at ``times`` (default: :func:`animation_times` at ``fps``).

    Nodes the animation does not touch keep their rest transforms; morph weights default to the
    node's (or mesh's) default weights.
    """
    idx = model.animation_index(animation)
    anim = model.animations[idx]
    times = animation_times(model, idx, fps) if times is None else np.asarray(times, dtype=np.float64).reshape(-1)
    f = len(times)
    tr = np.repeat(model.rest_translation[None], f, 0)
    rot = np.repeat(model.rest_rotation[None], f, 0)
    sc = np.repeat(model.rest_scale[None], f, 0)
    weights = {mn.node: np.repeat(mn.default_weights[None], f, 0) for mn in model.mesh_nodes}
    animated: Dict[str, set] = {"translation": set(), "rotation": set(), "scale": set(), "weights": set()}
    for ch in anim.channels:
        v = sample_channel(ch, times)
        animated[ch.path].add(ch.node)
        if ch.path == "translation":
            tr[:, ch.node] = v
        elif ch.path == "rotation":
            rot[:, ch.node] = v
        elif ch.path == "scale":
            sc[:, ch.node] = v
        elif ch.node in weights and v.shape[1] == weights[ch.node].shape[1]:
            weights[ch.node] = v
    return AnimationPose(times, tr, rot, sc, weights, animated)


# ----------------------------------------------------------------------------------------------
# writing


def _pad4(b: bytes, fill: bytes = b"\x00") -> bytes:
    return b + fill * ((4 - len(b) % 4) % 4)


def write_glb(path: PathLike, doc: dict, blob: bytes) -> pathlib.Path:
    """Write a GLB container (JSON chunk + one BIN chunk) atomically."""
    js = _pad4(json.dumps(doc, separators=(",", ":")).encode("utf-8"), b" ")
    bn = _pad4(blob)
    total = 12 + 8 + len(js) + (8 + len(bn) if bn else 0)
    out = struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<I4s", len(js), b"JSON") + js
    if bn:
        out += struct.pack("<I4s", len(bn), b"BIN\x00") + bn
    with atomic_path(path) as tmp:
        tmp.write_bytes(out)
    return pathlib.Path(path)


def read_glb_raw(path: PathLike) -> tuple:
    """``(json_dict, bin_bytes)`` of a GLB file, checking the container (magic, version, lengths)."""
    path = pathlib.Path(path)
    data = path.read_bytes()
    if len(data) < 20:
        raise InputError(f"{path}: too short for a GLB file ({len(data)} bytes)")
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    if magic != b"glTF" or version != 2 or length != len(data):
        raise InputError(f"{path}: not a GLB 2.0 container (magic {magic!r}, version {version}, "
                         f"length {length} vs {len(data)} bytes)")
    off, doc, blob = 12, None, b""
    while off < len(data):
        clen, ctype = struct.unpack_from("<I4s", data, off)
        chunk = data[off + 8: off + 8 + clen]
        if len(chunk) != clen or clen % 4:
            raise InputError(f"{path}: chunk {ctype!r} at byte {off} is truncated or not 4-byte aligned")
        if ctype == b"JSON":
            doc = json.loads(chunk.decode("utf-8"))
        elif ctype == b"BIN\x00":
            blob = chunk
        off += 8 + clen
    if doc is None:
        raise InputError(f"{path}: GLB without a JSON chunk")
    return doc, blob


def _normalise_skin_weights(g, buffers, doc: dict, add_accessor, model_path: pathlib.Path) -> None:
    """Point skinned primitives whose weights do not sum to one at normalised copies (float32).

    The rig normalises weights when it is built, as three.js does when it plays such a file, so the
    written file plays the same; without this, a model like RobotExpressive (hand weights summing to
    up to 1.755) makes every output fail the Khronos validator (ACCESSOR_WEIGHTS_NON_NORMALIZED).
    """
    done: Dict[tuple, tuple] = {}
    for m_i, mesh in enumerate(doc.get("meshes", [])):
        for prim in mesh.get("primitives", []):
            attrs = prim.get("attributes", {})
            keys = [k for k in (f"WEIGHTS_{i}" for i in range(8)) if k in attrs]
            if not keys:
                continue
            ids = tuple(attrs[k] for k in keys)
            if ids not in done:
                sets = [read_accessor(g, buffers, i, model_path) for i in ids]
                total = sum(w.sum(1) for w in sets)
                if np.abs(total - 1.0).max() <= 2e-4 or np.any(total <= 0):  # fine, or beyond repair here
                    done[ids] = ids
                else:
                    done[ids] = tuple(add_accessor(w / total[:, None], "VEC4") for w in sets)
            for k, acc in zip(keys, done[ids]):
                attrs[k] = acc


def write_animated_gltf(model_path: PathLike, out_path: PathLike, times, *, name: str = "retargeted",
                        translation: Optional[Dict[int, np.ndarray]] = None,
                        rotation: Optional[Dict[int, np.ndarray]] = None,
                        scale: Optional[Dict[int, np.ndarray]] = None,
                        weights: Optional[Dict[int, np.ndarray]] = None,
                        keep_animations: bool = True) -> pathlib.Path:
    """Write ``model_path`` with one more animation as a GLB at ``out_path``.

    The model's JSON and buffers are copied as they are (external buffers and images packed into the
    GLB binary chunk); the new animation has LINEAR samplers on ``times``.

    Args:
        model_path: the ``.glb``/``.gltf`` model.
        out_path: the ``.glb`` to write (atomically).
        times: ``(F,)`` increasing seconds.
        translation, rotation, scale: node index -> ``(F, 3)``, ``(F, 4)`` quaternions (x, y, z, w),
            ``(F, 3)`` local values.
        weights: node index of a mesh node -> ``(F, M)`` morph weights.
        name: the new animation's name.
        keep_animations: keep the model's own animations (the new one is appended last).

    Raises:
        InputError: the model cannot be read, a node index does not exist, arrays have wrong shapes or
            non-finite values.
        OutputError: the file cannot be written.

    Convention: local node transforms as in glTF (parent space, file units).
    """
    import pygltflib

    model_path, out_path = pathlib.Path(model_path), pathlib.Path(out_path)
    if out_path.suffix.lower() != ".glb":
        raise OutputError(f"{out_path}: expected a .glb output path")
    if not model_path.is_file():
        raise InputError(f"{model_path}: glTF file not found")
    try:
        g = pygltflib.GLTF2().load(str(model_path))
    except Exception as exc:
        raise InputError(f"{model_path}: cannot read glTF ({type(exc).__name__}: {exc})") from None
    buffers = _buffer_bytes(g, model_path)
    # the file's own JSON, not a re-serialisation: extensions and extras pass through untouched
    if model_path.suffix.lower() == ".glb":
        doc = read_glb_raw(model_path)[0]
    else:
        try:
            doc = json.loads(model_path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InputError(f"{model_path}: cannot read glTF JSON ({exc})") from None
    times = np.asarray(times, dtype=np.float64).reshape(-1)
    f = len(times)
    if f == 0 or not np.isfinite(times).all() or np.any(np.diff(times) <= 0):
        raise InputError(f"times: expected increasing finite seconds, got {times[:5]}...")
    n_nodes = len(doc.get("nodes", []))

    # pack all buffers into one blob, remapping bufferViews
    blob = bytearray()
    starts = []
    for data in buffers:
        blob += b"\x00" * ((8 - len(blob) % 8) % 8)
        starts.append(len(blob))
        blob += data
    for view in doc.get("bufferViews", []):
        view["byteOffset"] = starts[view.get("buffer", 0)] + view.get("byteOffset", 0)
        view["buffer"] = 0
    for i, img in enumerate(doc.get("images", [])):
        uri = img.get("uri")
        if uri is None:
            continue
        if uri.startswith("data:"):
            data = base64.b64decode(uri.split(",", 1)[1])
            mime = uri[5:].split(";")[0] or "image/png"
        else:
            p = _resolve_inside(model_path.parent, uri, f"images[{i}]", model_path)
            data = p.read_bytes()
            mime = "image/jpeg" if p.suffix.lower() in (".jpg", ".jpeg") else "image/png"
        blob += b"\x00" * ((8 - len(blob) % 8) % 8)
        doc.setdefault("bufferViews", []).append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(data)})
        blob += data
        img.pop("uri")
        img["bufferView"] = len(doc["bufferViews"]) - 1
        img["mimeType"] = mime

    def add_accessor(arr: np.ndarray, kind: str, with_bounds: bool = False) -> int:
        nonlocal blob
        arr = np.ascontiguousarray(arr, dtype=np.float32)
        blob += b"\x00" * ((4 - len(blob) % 4) % 4)
        doc.setdefault("bufferViews", []).append({"buffer": 0, "byteOffset": len(blob), "byteLength": arr.nbytes})
        blob += arr.tobytes()
        acc = {"bufferView": len(doc["bufferViews"]) - 1, "componentType": 5126, "count": int(arr.shape[0]),
               "type": kind}
        if with_bounds:  # required for animation inputs; harmless elsewhere
            flat = arr.reshape(arr.shape[0], -1)
            acc["min"] = [float(v) for v in flat.min(0)]
            acc["max"] = [float(v) for v in flat.max(0)]
        doc.setdefault("accessors", []).append(acc)
        return len(doc["accessors"]) - 1

    _normalise_skin_weights(g, buffers, doc, add_accessor, model_path)
    samplers, channels = [], []
    t_acc = add_accessor(times[:, None], "SCALAR", with_bounds=True)
    groups = (("translation", translation, 3, "VEC3"), ("rotation", rotation, 4, "VEC4"), ("scale", scale, 3, "VEC3"))
    for path_name, tracks, width, kind in groups:
        for node, values in sorted((tracks or {}).items()):
            values = np.asarray(values, dtype=np.float64)
            if not 0 <= int(node) < n_nodes:
                raise InputError(f"{path_name}: node {node} does not exist in {model_path} ({n_nodes} nodes)")
            if values.shape != (f, width) or not np.isfinite(values).all():
                raise InputError(f"{path_name}[{node}]: expected finite values of shape ({f}, {width}), "
                                 f"got {values.shape}")
            if path_name == "rotation":
                values = values / np.linalg.norm(values, axis=1, keepdims=True)
                # keep consecutive quaternions in one hemisphere so LINEAR (slerp) takes the short way
                for i in range(1, f):
                    if np.dot(values[i], values[i - 1]) < 0:
                        values[i] = -values[i]
            samplers.append({"input": t_acc, "output": add_accessor(values, kind, with_bounds=True),
                             "interpolation": "LINEAR"})
            channels.append({"sampler": len(samplers) - 1, "target": {"node": int(node), "path": path_name}})
    for node, values in sorted((weights or {}).items()):
        values = np.asarray(values, dtype=np.float64)
        node_doc = doc["nodes"][int(node)] if 0 <= int(node) < n_nodes else None
        if node_doc is None or "mesh" not in node_doc:
            raise InputError(f"weights: node {node} is not a mesh node of {model_path}")
        if values.ndim != 2 or values.shape[0] != f or not np.isfinite(values).all():
            raise InputError(f"weights[{node}]: expected finite values of shape ({f}, M), got {values.shape}")
        samplers.append({"input": t_acc, "output": add_accessor(values.reshape(-1, 1), "SCALAR", with_bounds=True),
                         "interpolation": "LINEAR"})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": int(node), "path": "weights"}})
    anims = doc.get("animations", []) if keep_animations else []
    anims.append({"name": name, "samplers": samplers, "channels": channels})
    doc["animations"] = anims
    doc["buffers"] = [{"byteLength": len(_pad4(bytes(blob)))}]
    doc.setdefault("asset", {"version": "2.0"})
    return write_glb(out_path, doc, bytes(blob))


__all__ = ["GltfModel", "GltfMeshNode", "GltfPrimitive", "GltfSkin", "GltfAnimation", "GltfChannel", "AnimationPose",
           "load_gltf", "read_accessor", "sample_channel", "sample_pose", "animation_times", "quat_to_matrix",
           "matrix_to_quat", "trs_matrix", "write_animated_gltf", "write_glb", "read_glb_raw"]
