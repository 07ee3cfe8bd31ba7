"""Reading skinned glTF 2.0 models: the data model, accessors, ``load_gltf`` and raw GLB containers.

Reading uses pygltflib for the JSON and numpy for the accessors (byteStride, normalized integers,
sparse accessors, accessors without a bufferView). Buffers and images resolve inside the model's
folder (or from the GLB's binary chunk, or ``data:`` URIs); ``http(s)`` URIs and paths that escape
the folder are refused: nothing is downloaded. Conventions: see :mod:`torchretarget.io.gltf`.
"""
from __future__ import annotations

import base64
import json
import pathlib
import struct
from dataclasses import dataclass, field
from typing import List, Optional, Sequence, Union

import numpy as np

from ...core.errors import InputError, warn
from ...core.rotations import matrix_to_quat

PathLike = Union[str, pathlib.Path]

_COMPONENT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_NCOMP = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_NORM_DIV = {np.int8: 127.0, np.uint8: 255.0, np.int16: 32767.0, np.uint16: 65535.0, np.uint32: 4294967295.0}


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
        warn(f"{path}: {where}: matrix has shear; it is approximated by translation, rotation and scale")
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
