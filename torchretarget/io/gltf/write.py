"""Writing glTF: GLB containers, and a model with a new animation appended (buffers copied as they are,
packed into one binary chunk), so the result opens in Blender and three.js like the original."""
from __future__ import annotations

import base64
import json
import pathlib
import struct
from typing import Dict, Optional

import numpy as np

from ...core.errors import InputError, OutputError
from ..files import atomic_path

from .read import PathLike, _buffer_bytes, _resolve_inside, read_accessor, read_glb_raw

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
