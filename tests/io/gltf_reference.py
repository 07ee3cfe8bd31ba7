"""An independent glTF 2.0 evaluator for the tests, in plain numpy (no pygltflib, nothing from the package).

It reads the container and the accessors itself (byteStride, sparse accessors, normalised integers),
walks the node hierarchy with 4x4 matrices (``matrix`` or T @ R @ S), samples every channel by the
spec's rules (STEP, LINEAR with slerp for rotations, CUBICSPLINE Hermite with tangents scaled by the
key interval) and skins vertex by vertex, influence slot by influence slot. Where the spec leaves the
reading open it follows three.js: float skin weights are normalised per vertex, and a skinned mesh
ignores its node transform. Vertices come in the package's order: mesh nodes of the default scene in
node-index order, primitives in order, vertices as stored.

``feature_gltf(path)`` writes a small skinned model that uses what the real files do not: a node
``matrix``, interleaved (strided) vertex data, normalised uint8 weights, a sparse morph target, STEP
and CUBICSPLINE samplers, a scale channel, and a camera node with its own animation channel.
"""
from __future__ import annotations

import json
import pathlib
import struct

import numpy as np

_DTYPE = {5120: "<i1", 5121: "<u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
_NCOMP = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}


class Reference:
    def __init__(self, path):
        path = pathlib.Path(path)
        data = path.read_bytes()
        self.bin = b""
        if data[:4] == b"glTF":
            off = 12
            while off < len(data):
                length, kind = struct.unpack_from("<I4s", data, off)
                chunk = data[off + 8: off + 8 + length]
                if kind == b"JSON":
                    self.doc = json.loads(chunk)
                elif kind == b"BIN\x00":
                    self.bin = chunk
                off += 8 + length
        else:
            self.doc = json.loads(data)
        self.buffers = []
        for buf in self.doc.get("buffers", []):
            uri = buf.get("uri")
            self.buffers.append(self.bin if uri is None else (path.parent / uri).read_bytes())
        self.nodes = self.doc["nodes"]
        self._cache = {}
        self.parent = {c: i for i, n in enumerate(self.nodes) for c in n.get("children", [])}

    # -- accessors
    def _read(self, view_index, offset, dtype, ncomp, count):
        view = self.doc["bufferViews"][view_index]
        buf = self.buffers[view.get("buffer", 0)]
        size = np.dtype(dtype).itemsize * ncomp
        stride = view.get("byteStride", size)
        base = view.get("byteOffset", 0) + offset
        out = np.zeros((count, ncomp), dtype=dtype)
        for i in range(count):  # element by element: byteStride as the spec defines it
            out[i] = np.frombuffer(buf, dtype=dtype, count=ncomp, offset=base + i * stride)
        return out

    def accessor(self, index):
        if index not in self._cache:
            self._cache[index] = self._accessor(index)
        return self._cache[index]

    def _accessor(self, index):
        acc = self.doc["accessors"][index]
        dtype, ncomp, count = _DTYPE[acc["componentType"]], _NCOMP[acc["type"]], acc["count"]
        if "bufferView" in acc:
            out = self._read(acc["bufferView"], acc.get("byteOffset", 0), dtype, ncomp, count)
        else:
            out = np.zeros((count, ncomp), dtype=dtype)
        sp = acc.get("sparse")
        if sp:
            idx = self._read(sp["indices"]["bufferView"], sp["indices"].get("byteOffset", 0),
                             _DTYPE[sp["indices"]["componentType"]], 1, sp["count"])[:, 0]
            vals = self._read(sp["values"]["bufferView"], sp["values"].get("byteOffset", 0), dtype, ncomp,
                              sp["count"])
            out[idx.astype(np.int64)] = vals
        if acc.get("normalized"):
            bits = np.dtype(dtype).itemsize * 8
            if np.dtype(dtype).kind == "u":
                return out.astype(np.float64) / (2 ** bits - 1)
            return np.maximum(out.astype(np.float64) / (2 ** (bits - 1) - 1), -1.0)
        if np.dtype(dtype).kind == "f":
            return out.astype(np.float64)
        return out.astype(np.int64)

    # -- animation
    def clip_times(self, anim_index, fps):
        anim = self.doc["animations"][anim_index]
        inputs = [self.accessor(s["input"])[:, 0] for s in anim["samplers"]]
        start, end = min(t[0] for t in inputs), max(t[-1] for t in inputs)
        return start + np.arange(int(np.floor((end - start) * fps + 1e-6)) + 1) / fps

    @staticmethod
    def _slerp(a, b, u):
        if np.dot(a, b) < 0:
            b = -b
        d = min(abs(np.dot(a, b)), 1.0)
        th = np.arccos(d)
        if th < 1e-9:
            q = (1 - u) * a + u * b
        else:
            q = (np.sin((1 - u) * th) * a + np.sin(u * th) * b) / np.sin(th)
        return q / np.linalg.norm(q)

    def sample(self, sampler, path, t):
        times = self.accessor(sampler["input"])[:, 0]
        vals = self.accessor(sampler["output"]).reshape(-1)
        interp = sampler.get("interpolation", "LINEAR")
        k = len(times)
        vals = vals.reshape(k * 3 if interp == "CUBICSPLINE" else k, -1)
        if interp == "CUBICSPLINE":
            a, v, b = vals[0::3], vals[1::3], vals[2::3]
        else:
            v = vals
        if t <= times[0] or k == 1:
            out = v[0]
        elif t >= times[-1]:
            out = v[-1]
        else:
            i = int(np.nonzero(times <= t)[0][-1])
            td = times[i + 1] - times[i]
            u = (t - times[i]) / td
            if interp == "STEP":
                out = v[i]
            elif interp == "CUBICSPLINE":
                out = ((2 * u ** 3 - 3 * u ** 2 + 1) * v[i] + td * (u ** 3 - 2 * u ** 2 + u) * b[i]
                       + (-2 * u ** 3 + 3 * u ** 2) * v[i + 1] + td * (u ** 3 - u ** 2) * a[i + 1])
            elif path == "rotation":
                out = self._slerp(v[i], v[i + 1], u)
            else:
                out = (1 - u) * v[i] + u * v[i + 1]
        if path == "rotation":
            out = out / np.linalg.norm(out)
        return out

    @staticmethod
    def _matrix(t, q, s):
        x, y, z, w = q
        r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        m = np.eye(4)
        m[:3, :3] = r @ np.diag(s)
        m[:3, 3] = t
        return m

    def vertices(self, anim_index, t):
        """``(V, 3)`` world positions at time ``t`` of animation ``anim_index`` (None: rest)."""
        over = {}
        if anim_index is not None:
            anim = self.doc["animations"][anim_index]
            for ch in anim["channels"]:
                tgt = ch["target"]
                if "node" in tgt:
                    over[(tgt["node"], tgt["path"])] = self.sample(anim["samplers"][ch["sampler"]], tgt["path"], t)
        local = []
        for i, n in enumerate(self.nodes):
            if "matrix" in n and not any((i, p) in over for p in ("translation", "rotation", "scale")):
                local.append(np.array(n["matrix"], dtype=np.float64).reshape(4, 4).T)
                continue
            tr = over.get((i, "translation"), np.array(n.get("translation", [0, 0, 0]), dtype=np.float64))
            q = np.array(over.get((i, "rotation"), n.get("rotation", [0, 0, 0, 1])), dtype=np.float64)
            sc = over.get((i, "scale"), np.array(n.get("scale", [1, 1, 1]), dtype=np.float64))
            local.append(self._matrix(tr, q / np.linalg.norm(q), sc))
        world = {}

        def world_of(i):
            if i not in world:
                world[i] = local[i] if i not in self.parent else world_of(self.parent[i]) @ local[i]
            return world[i]

        scene = self.doc["scenes"][self.doc.get("scene", 0)]
        in_scene, stack = set(), list(scene["nodes"])
        while stack:
            i = stack.pop()
            in_scene.add(i)
            stack += self.nodes[i].get("children", [])
        out = []
        for i in sorted(in_scene):
            node = self.nodes[i]
            if "mesh" not in node:
                continue
            mesh = self.doc["meshes"][node["mesh"]]
            n_targets = len(mesh["primitives"][0].get("targets", []))
            weights = np.array(node.get("weights", mesh.get("weights", [0.0] * n_targets)), dtype=np.float64)
            weights = over.get((i, "weights"), weights)
            for prim in mesh["primitives"]:
                pos = self.accessor(prim["attributes"]["POSITION"])
                for m, target in enumerate(prim.get("targets", [])):
                    if "POSITION" in target:
                        pos = pos + weights[m] * self.accessor(target["POSITION"])
                homog = np.concatenate([pos, np.ones((len(pos), 1))], 1)
                if "skin" not in node:
                    out.append((homog @ world_of(i).T)[:, :3])
                    continue
                skin = self.doc["skins"][node["skin"]]
                ibm = self.accessor(skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)
                joint_m = np.stack([world_of(j) @ ibm[k] for k, j in enumerate(skin["joints"])])
                js = [self.accessor(prim["attributes"]["JOINTS_0"])]
                ws = [self.accessor(prim["attributes"]["WEIGHTS_0"])]
                if "JOINTS_1" in prim["attributes"]:
                    js.append(self.accessor(prim["attributes"]["JOINTS_1"]))
                    ws.append(self.accessor(prim["attributes"]["WEIGHTS_1"]))
                jj, ww = np.concatenate(js, 1), np.concatenate(ws, 1).astype(np.float64)
                ww = ww / ww.sum(1, keepdims=True)  # three.js normalises unnormalised weights
                skinned = np.zeros((len(pos), 3))
                for slot in range(jj.shape[1]):  # each vertex: sum_k w_k (W_jk IBM_jk) v
                    m = joint_m[jj[:, slot]]
                    skinned += ww[:, slot, None] * np.einsum("vab,vb->va", m, homog)[:, :3]
                out.append(skinned)
        return np.concatenate(out, 0)


def feature_gltf(path) -> pathlib.Path:
    """A two-joint skinned strip (12 vertices) with the features listed in the module docstring."""
    path = pathlib.Path(path)
    blob = bytearray()
    views, accessors = [], []

    def add(arr, ctype, kind, stride=None, normalized=False, minmax=False):
        arr = np.ascontiguousarray(arr)
        while len(blob) % 4:
            blob.append(0)
        view = {"buffer": 0, "byteOffset": len(blob), "byteLength": arr.nbytes}
        if stride:
            view["byteStride"] = stride
        blob.extend(arr.tobytes())
        views.append(view)
        acc = {"bufferView": len(views) - 1, "componentType": ctype, "count": int(arr.shape[0]), "type": kind}
        if normalized:
            acc["normalized"] = True
        if minmax:
            flat = arr.reshape(arr.shape[0], -1).astype(np.float64)
            acc["min"], acc["max"] = flat.min(0).tolist(), flat.max(0).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    ys = np.repeat(np.arange(6, dtype=np.float32) * 0.4, 2)
    xs = np.tile(np.array([-0.2, 0.2], dtype=np.float32), 6)
    pos = np.stack([xs, ys, np.zeros_like(xs)], 1).astype(np.float32)
    # interleaved POSITION + a dummy VEC3 (normals) with byteStride 24
    inter = np.concatenate([pos, np.tile(np.array([[0, 0, 1]], np.float32), (12, 1))], 1)
    a_pos = add(inter, 5126, "VEC3", stride=24, minmax=False)
    accessors[a_pos]["min"] = pos.min(0).tolist()
    accessors[a_pos]["max"] = pos.max(0).tolist()
    joints = np.zeros((12, 4), np.uint8)
    joints[:, 1] = 1
    w1 = np.clip(ys / 2.0, 0, 1)
    weights = np.zeros((12, 4), np.uint8)
    weights[:, 1] = np.round(w1 * 255).astype(np.uint8)
    weights[:, 0] = 255 - weights[:, 1]
    a_j = add(joints, 5121, "VEC4")
    a_w = add(weights, 5121, "VEC4", normalized=True)
    idx = []
    for r in range(5):
        a, b, c, d = 2 * r, 2 * r + 1, 2 * r + 2, 2 * r + 3
        idx += [a, b, d, a, d, c]
    a_i = add(np.array(idx, np.uint16), 5123, "SCALAR")
    # sparse morph target: two vertices move
    sp_idx = add(np.array([10, 11], np.uint16), 5123, "SCALAR")
    sp_val = add(np.array([[0.0, 0.3, 0.1], [0.0, 0.3, -0.1]], np.float32), 5126, "VEC3")
    accessors[sp_idx] = None
    accessors[sp_val] = None
    accessors.append({"componentType": 5126, "count": 12, "type": "VEC3", "min": [0, 0, -0.1], "max": [0, 0.3, 0.1],
                      "sparse": {"count": 2, "indices": {"bufferView": len(views) - 2, "componentType": 5123},
                                 "values": {"bufferView": len(views) - 1}}})
    a_morph = len(accessors) - 1
    ibm = np.stack([np.eye(4), np.linalg.inv(_translate(0, 1.0, 0))]).astype(np.float32)
    a_ibm = add(ibm.transpose(0, 2, 1).reshape(2, 16), 5126, "MAT4")
    t = np.array([0.0, 0.5, 1.0, 1.5], np.float32)
    a_t = add(t[:, None], 5126, "SCALAR", minmax=True)
    ang = np.array([0.0, 0.6, -0.4, 0.2])
    quats = np.stack([np.zeros(4), np.zeros(4), np.sin(ang / 2), np.cos(ang / 2)], 1).astype(np.float32)
    # CUBICSPLINE rotation: (in-tangent, value, out-tangent) per key
    cub = np.stack([np.full((4, 4), 0.05), quats, np.full((4, 4), -0.05)], 1).reshape(-1, 4).astype(np.float32)
    a_rot = add(cub, 5126, "VEC4")
    a_step = add(np.array([[0, 1, 0], [0.1, 1, 0], [0.25, 1, 0], [0.0, 1.1, 0]], np.float32), 5126, "VEC3")
    a_scale = add(np.array([[1, 1, 1], [1.2, 1, 1], [1, 0.8, 1], [1, 1, 1]], np.float32), 5126, "VEC3")
    a_mw = add(np.array([0.0, 1.0, 0.5, 0.0], np.float32)[:, None], 5126, "SCALAR")
    a_cam = add(np.array([[0, 0, 5], [1, 0, 5], [2, 0, 5], [3, 0, 5]], np.float32), 5126, "VEC3")
    root_m = _translate(0.5, 0.0, 0.0) @ _rot_y(np.pi / 4)
    doc = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0, 3, 4]}],
        "nodes": [
            {"name": "Root", "matrix": root_m.T.reshape(-1).tolist(), "children": [1]},
            {"name": "Lower", "children": [2]},
            {"name": "Upper", "translation": [0, 1.0, 0]},
            {"name": "Strip", "mesh": 0, "skin": 0},
            {"name": "Camera", "camera": 0, "translation": [0, 0, 5]},
        ],
        "cameras": [{"type": "perspective", "perspective": {"yfov": 0.8, "znear": 0.1}}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": a_pos, "JOINTS_0": a_j, "WEIGHTS_0": a_w},
                                    "indices": a_i, "targets": [{"POSITION": a_morph}]}],
                    "weights": [0.0], "extras": {"targetNames": ["Stretch"]}}],
        "skins": [{"joints": [1, 2], "inverseBindMatrices": a_ibm, "skeleton": 0}],
        "animations": [{"name": "Features", "samplers": [
            {"input": a_t, "output": a_rot, "interpolation": "CUBICSPLINE"},
            {"input": a_t, "output": a_step, "interpolation": "STEP"},
            {"input": a_t, "output": a_scale, "interpolation": "LINEAR"},
            {"input": a_t, "output": a_mw, "interpolation": "LINEAR"},
            {"input": a_t, "output": a_cam, "interpolation": "LINEAR"}],
            "channels": [{"sampler": 0, "target": {"node": 2, "path": "rotation"}},
                         {"sampler": 1, "target": {"node": 2, "path": "translation"}},
                         {"sampler": 2, "target": {"node": 1, "path": "scale"}},
                         {"sampler": 3, "target": {"node": 3, "path": "weights"}},
                         {"sampler": 4, "target": {"node": 4, "path": "translation"}}]}],
    }
    # drop the two placeholder accessors (their views serve the sparse accessor), renumbering
    keep = [i for i, a in enumerate(accessors) if a is not None]
    renum = {old: new for new, old in enumerate(keep)}
    doc["accessors"] = [accessors[i] for i in keep]

    def fix(obj):
        if isinstance(obj, dict):
            for key, val in obj.items():
                if key in ("POSITION", "JOINTS_0", "WEIGHTS_0", "indices", "inverseBindMatrices", "input",
                           "output") and isinstance(val, int):
                    obj[key] = renum[val]
                else:
                    fix(val)
        elif isinstance(obj, list):
            for v in obj:
                fix(v)

    for key in ("meshes", "skins", "animations"):
        fix(doc[key])
    doc["bufferViews"] = views
    while len(blob) % 4:
        blob.append(0)
    doc["buffers"] = [{"byteLength": len(blob)}]
    return write_glb(path, doc, blob)


def write_glb(path, doc: dict, blob) -> pathlib.Path:
    """A GLB file from its JSON ``doc`` and binary chunk ``blob`` (both padded to 4 bytes)."""
    js = json.dumps(doc).encode()
    js += b" " * ((4 - len(js) % 4) % 4)
    out = struct.pack("<4sII", b"glTF", 2, 12 + 8 + len(js) + 8 + len(blob))
    out += struct.pack("<I4s", len(js), b"JSON") + js + struct.pack("<I4s", len(blob), b"BIN\x00") + bytes(blob)
    path.write_bytes(out)
    return path


def _translate(x, y, z):
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m


def _rot_y(a):
    m = np.eye(4)
    m[0, 0], m[0, 2], m[2, 0], m[2, 2] = np.cos(a), np.sin(a), -np.sin(a), np.cos(a)
    return m
