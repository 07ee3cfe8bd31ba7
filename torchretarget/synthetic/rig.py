"""A tiny rigged character built in code: a bent cylinder with three joints, one morph target and a
"Bend" animation, written as a GLB. Used by the synthetic config and by tests that must run without
the shared data.

Convention: y up, metres; the cylinder stands on the origin along +y.
"""
from __future__ import annotations

import math
import pathlib
from typing import Union

import numpy as np

from ..io.gltf import write_glb


def rigged_cylinder_glb(path: Union[str, pathlib.Path], *, rings: int = 13, sides: int = 10, height: float = 3.0,
                        radius: float = 0.25, duration: float = 2.0, keys: int = 25, seed: int = 0) -> pathlib.Path:
    """Write the synthetic rigged cylinder to ``path`` (a ``.glb``) and return the path.

    Three joints (``Base`` at the origin, ``Middle`` at 1/3, ``Tip`` at 2/3 of the height) under a
    non-joint ``Armature`` node; JOINTS_0 as unsigned bytes, WEIGHTS_0 as floats (normalised),
    inverse bind matrices; a morph target ``Bulge`` (radial swelling); an animation ``Bend`` with
    LINEAR rotations of all joints, a translation of ``Base`` and the morph weight.
    """
    rng = np.random.default_rng(seed)
    joints_y = np.array([0.0, height / 3, 2 * height / 3])
    ys = np.linspace(0.0, height, rings)
    ang = np.linspace(0.0, 2 * math.pi, sides, endpoint=False)
    pos = np.array([[radius * math.cos(a), y, radius * math.sin(a)] for y in ys for a in ang], dtype=np.float32)
    faces = []
    for r in range(rings - 1):
        for s in range(sides):
            a, b = r * sides + s, r * sides + (s + 1) % sides
            c, d = a + sides, b + sides
            faces += [(a, c, b), (b, c, d)]
    faces = np.array(faces, dtype=np.uint16)
    # smooth weights: hat functions of the height around each joint's segment centre
    centres = np.array([height / 6, height / 2, 5 * height / 6])
    w = np.maximum(0.0, 1.0 - np.abs(pos[:, 1:2] - centres[None]) / (height / 3))
    w = (w / w.sum(1, keepdims=True)).astype(np.float32)
    weights = np.concatenate([w, np.zeros((len(pos), 1), np.float32)], 1)
    joints = np.tile(np.array([0, 1, 2, 0], dtype=np.uint8), (len(pos), 1))
    bulge = np.zeros_like(pos)
    bulge[:, [0, 2]] = pos[:, [0, 2]] * 0.5 * np.sin(math.pi * pos[:, 1:2] / height)
    ibm = np.stack([np.linalg.inv(np.array([[1, 0, 0, 0], [0, 1, 0, y], [0, 0, 1, 0], [0, 0, 0, 1]]))
                    for y in [joints_y[0], joints_y[1], joints_y[2]]]).astype(np.float32)
    t = np.linspace(0.0, duration, keys).astype(np.float32)
    phase = rng.uniform(0, 2 * math.pi)

    def quat(axis, angle):
        axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
        return np.concatenate([axis * math.sin(angle / 2), [math.cos(angle / 2)]])

    w_t = 2 * math.pi * t / duration
    rot = {k: np.stack([quat([0.2 * k, 0.3, 1.0], 0.5 * math.sin(wt + phase + k)) for wt in w_t]).astype(np.float32)
           for k in range(3)}
    base_tr = np.stack([0.3 * np.sin(w_t), 0.05 * np.sin(2 * w_t), np.zeros_like(w_t)], 1).astype(np.float32)
    morph_w = (0.5 + 0.5 * np.sin(w_t)).astype(np.float32)[:, None]

    blob = bytearray()
    views, accessors = [], []

    def add(arr: np.ndarray, ctype: int, kind: str, target=None, bounds=False, normalized=False) -> int:
        nonlocal blob
        data = np.ascontiguousarray(arr).tobytes()
        blob += b"\x00" * ((4 - len(blob) % 4) % 4)
        view = {"buffer": 0, "byteOffset": len(blob), "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        views.append(view)
        blob += data
        acc = {"bufferView": len(views) - 1, "componentType": ctype, "count": int(arr.shape[0]), "type": kind}
        if normalized:
            acc["normalized"] = True
        if bounds:
            flat = np.asarray(arr, dtype=np.float64).reshape(arr.shape[0], -1)
            acc["min"], acc["max"] = flat.min(0).tolist(), flat.max(0).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    a_pos = add(pos, 5126, "VEC3", 34962, bounds=True)
    a_idx = add(faces.reshape(-1), 5123, "SCALAR", 34963)
    a_j = add(joints, 5121, "VEC4", 34962)
    a_w = add(weights, 5126, "VEC4", 34962)
    a_bulge = add(bulge, 5126, "VEC3", 34962, bounds=True)
    a_ibm = add(ibm.transpose(0, 2, 1).reshape(3, 16), 5126, "MAT4")  # column-major
    a_t = add(t, 5126, "SCALAR", bounds=True)
    a_r = [add(rot[k], 5126, "VEC4") for k in range(3)]
    a_tr = add(base_tr, 5126, "VEC3")
    a_mw = add(morph_w.reshape(-1), 5126, "SCALAR")
    doc = {
        "asset": {"version": "2.0", "generator": "torchretarget.synthetic.rig"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [
            {"name": "Armature", "children": [1, 4]},
            {"name": "Base", "translation": [0.0, float(joints_y[0]), 0.0], "children": [2]},
            {"name": "Middle", "translation": [0.0, float(joints_y[1] - joints_y[0]), 0.0], "children": [3]},
            {"name": "Tip", "translation": [0.0, float(joints_y[2] - joints_y[1]), 0.0]},
            {"name": "Cylinder", "mesh": 0, "skin": 0},
        ],
        "meshes": [{"name": "Cylinder", "weights": [0.0], "extras": {"targetNames": ["Bulge"]},
                    "primitives": [{"attributes": {"POSITION": a_pos, "JOINTS_0": a_j, "WEIGHTS_0": a_w},
                                    "indices": a_idx, "mode": 4, "targets": [{"POSITION": a_bulge}]}]}],
        "skins": [{"joints": [1, 2, 3], "inverseBindMatrices": a_ibm, "skeleton": 1}],
        "animations": [{
            "name": "Bend",
            "samplers": [{"input": a_t, "output": a_r[k], "interpolation": "LINEAR"} for k in range(3)]
            + [{"input": a_t, "output": a_tr, "interpolation": "LINEAR"},
               {"input": a_t, "output": a_mw, "interpolation": "LINEAR"}],
            "channels": [{"sampler": k, "target": {"node": 1 + k, "path": "rotation"}} for k in range(3)]
            + [{"sampler": 3, "target": {"node": 1, "path": "translation"}},
               {"sampler": 4, "target": {"node": 4, "path": "weights"}}],
        }],
        "buffers": [{"byteLength": len(blob) + (4 - len(blob) % 4) % 4}],
        "bufferViews": views,
        "accessors": accessors,
    }
    return write_glb(path, doc, bytes(blob))
