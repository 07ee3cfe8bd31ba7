"""glTF in and out: accessors, samplers, bad files, and the animated GLB round trip."""
import json
import math
import struct
import warnings

import numpy as np
import pytest
import torch

from torchretarget.core.errors import InputError, RetargetWarning
from torchretarget.io.gltf import (GltfChannel, load_gltf, read_glb_raw, sample_channel, sample_pose,
                                   write_animated_gltf, write_glb)
from torchretarget.rig import load_rig, sample_animation, save_animation
from torchretarget.synthetic.rig import rigged_cylinder_glb


def test_accessors_stride_normalized_sparse(tmp_path):
    # interleaved positions (12 bytes of xyz + 4 bytes padding per vertex: byteStride 16)
    pos = np.arange(9, dtype=np.float32).reshape(3, 3)
    inter = b"".join(row.tobytes() + b"\xff\xff\xff\xff" for row in pos)
    ub = np.array([[0, 255, 51, 102]] * 3, dtype=np.uint8).tobytes()  # normalized -> 0, 1, 0.2, 0.4
    sh = np.array([-32767, 32767, 0, -32768], dtype=np.int16).tobytes()  # normalized short, clamps at -1
    sp_idx = np.array([1], dtype=np.uint16).tobytes() + b"\x00\x00"
    sp_val = np.array([5.0, 6.0, 7.0], dtype=np.float32).tobytes()
    parts = [inter, ub, sh, sp_idx, sp_val]
    offs = np.cumsum([0] + [len(p) for p in parts])
    blob = b"".join(parts)
    doc = {
        "asset": {"version": "2.0"}, "scenes": [{"nodes": [0]}], "nodes": [{"name": "n", "mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
        "buffers": [{"byteLength": len(blob)}],
        "bufferViews": [{"buffer": 0, "byteOffset": int(offs[0]), "byteLength": len(inter), "byteStride": 16},
                        {"buffer": 0, "byteOffset": int(offs[1]), "byteLength": len(ub)},
                        {"buffer": 0, "byteOffset": int(offs[2]), "byteLength": len(sh)},
                        {"buffer": 0, "byteOffset": int(offs[3]), "byteLength": len(sp_idx)},
                        {"buffer": 0, "byteOffset": int(offs[4]), "byteLength": len(sp_val)}],
        "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3"},
                      {"bufferView": 1, "componentType": 5121, "count": 3, "type": "VEC4", "normalized": True},
                      {"bufferView": 2, "componentType": 5122, "count": 1, "type": "VEC4", "normalized": True},
                      {"componentType": 5126, "count": 3, "type": "VEC3",
                       "sparse": {"count": 1, "indices": {"bufferView": 3, "componentType": 5123},
                                  "values": {"bufferView": 4}}}],
    }
    path = write_glb(tmp_path / "tiny.glb", doc, blob)
    import pygltflib

    from torchretarget.io.gltf import _buffer_bytes, read_accessor
    g = pygltflib.GLTF2().load(str(path))
    bufs = _buffer_bytes(g, path)
    assert np.array_equal(read_accessor(g, bufs, 0, path), pos.astype(np.float64))
    assert np.allclose(read_accessor(g, bufs, 1, path)[0], [0.0, 1.0, 0.2, 0.4])
    assert np.allclose(read_accessor(g, bufs, 2, path)[0], [-1.0, 1.0, 0.0, -1.0])
    assert np.array_equal(read_accessor(g, bufs, 3, path), [[0, 0, 0], [5, 6, 7], [0, 0, 0]])
    model = load_gltf(path)
    assert model.mesh_nodes[0].primitives[0].faces.shape == (1, 3)  # non-indexed triangles


def test_sampler_rules_closed_form():
    t = np.array([0.0, 1.0])
    lin = GltfChannel(0, "translation", t, np.array([[0.0, 0, 0], [2.0, 4, 6]]), "LINEAR")
    assert np.allclose(sample_channel(lin, [0.25, -1.0, 3.0]), [[0.5, 1, 1.5], [0, 0, 0], [2, 4, 6]])
    step = GltfChannel(0, "translation", t, lin.values, "STEP")
    assert np.allclose(sample_channel(step, [0.99, 1.0]), [[0, 0, 0], [2, 4, 6]])
    # Hermite with zero tangents from 0 to 1 is the smoothstep 3u^2 - 2u^3
    cubic_vals = np.zeros((2, 3, 1))
    cubic_vals[1, 1, 0] = 1.0
    cub = GltfChannel(0, "scale", t, cubic_vals, "CUBICSPLINE")
    u = np.array([0.1, 0.5, 0.8])
    assert np.allclose(sample_channel(cub, u)[:, 0], 3 * u ** 2 - 2 * u ** 3)
    # slerp halfway between identity and 90 degrees about z is 45 degrees about z
    q90 = [0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)]
    rot = GltfChannel(0, "rotation", t, np.array([[0.0, 0, 0, 1], q90]), "LINEAR")
    assert np.allclose(sample_channel(rot, [0.5])[0], [0, 0, math.sin(math.pi / 8), math.cos(math.pi / 8)])
    # the short way round: q and -q are the same rotation
    rot2 = GltfChannel(0, "rotation", t, np.array([[0.0, 0, 0, 1], [-v for v in q90]]), "LINEAR")
    assert np.allclose(np.abs(sample_channel(rot2, [0.5])[0]), [0, 0, math.sin(math.pi / 8), math.cos(math.pi / 8)])


def _corrupt(src, dst, edit):
    doc, blob = read_glb_raw(src)
    edit(doc)
    return write_glb(dst, doc, blob)


def test_bad_files_name_the_file_and_the_part(tmp_path):
    src = rigged_cylinder_glb(tmp_path / "ok.glb")
    bad = _corrupt(src, tmp_path / "long.glb", lambda d: d["accessors"][0].update(count=10 ** 6))
    with pytest.raises(InputError, match=r"long\.glb: accessors\[0\]: reads bytes"):
        load_gltf(bad)
    bad = _corrupt(src, tmp_path / "idx.glb", lambda d: d["meshes"][0]["primitives"][0].update(indices=99))
    with pytest.raises(InputError, match=r"idx\.glb: accessor 99 does not exist"):
        load_gltf(bad)
    url = _corrupt(src, tmp_path / "url.glb", lambda d: d["buffers"][0].update(uri="https://example.com/b.bin"))
    with pytest.raises(InputError, match="is a URL"):
        load_gltf(url)
    up = _corrupt(src, tmp_path / "up.glb", lambda d: d["buffers"][0].update(uri="../../etc/passwd"))
    with pytest.raises(InputError, match="outside the model's folder"):
        load_gltf(up)

    def noskin(d):
        d["nodes"][4].pop("skin")
        d.pop("skins")
    with pytest.raises(InputError, match=r"noskin\.glb: the model has no skinned mesh"):
        load_rig(_corrupt(src, tmp_path / "noskin.glb", noskin))
    (tmp_path / "junk.glb").write_bytes(b"not a gltf at all")
    with pytest.raises(InputError, match=r"junk\.glb: cannot read glTF"):
        load_gltf(tmp_path / "junk.glb")
    (tmp_path / "ok.txt").write_text("x")
    with pytest.raises(InputError, match="expected a .glb or .gltf"):
        load_gltf(tmp_path / "ok.txt")


def test_external_buffers_inside_the_folder_load_and_pack(tmp_path):
    src = rigged_cylinder_glb(tmp_path / "c.glb")
    doc, blob = read_glb_raw(src)
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "c.bin").write_bytes(blob)
    doc["buffers"][0]["uri"] = "c.bin"
    (tmp_path / "sub" / "c.gltf").write_text(json.dumps(doc))
    a, b = load_gltf(src), load_gltf(tmp_path / "sub" / "c.gltf")
    assert np.array_equal(a.mesh_nodes[0].primitives[0].positions, b.mesh_nodes[0].primitives[0].positions)
    rig = load_rig(tmp_path / "sub" / "c.gltf", dtype=torch.float64)
    params, verts = sample_animation(tmp_path / "sub" / "c.gltf", rig=rig, fps=8)
    out = save_animation(rig, tmp_path / "out.glb", params, fps=8)
    validate_glb(out)


def validate_glb(path):
    """Structural checks a glTF validator makes: container, JSON, references, bounds, samplers."""
    raw = path.read_bytes()
    magic, version, length = struct.unpack_from("<4sII", raw, 0)
    assert magic == b"glTF" and version == 2 and length == len(raw) and length % 4 == 0
    doc, blob = read_glb_raw(path)
    assert doc["asset"]["version"] == "2.0"
    assert len(doc["buffers"]) == 1 and "uri" not in doc["buffers"][0] and doc["buffers"][0]["byteLength"] <= len(blob)

    def no_nulls(o, where="doc"):
        assert o is not None, where
        if isinstance(o, dict):
            for k, v in o.items():
                no_nulls(v, f"{where}.{k}")
        elif isinstance(o, list):
            for i, v in enumerate(o):
                no_nulls(v, f"{where}[{i}]")
    no_nulls(doc)
    sizes = {5120: 1, 5121: 1, 5122: 2, 5123: 2, 5125: 4, 5126: 4}
    ncomp = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}
    for i, v in enumerate(doc["bufferViews"]):
        assert v["byteOffset"] + v["byteLength"] <= len(blob), f"bufferViews[{i}]"
    for i, a in enumerate(doc["accessors"]):
        if "bufferView" not in a:
            continue
        v = doc["bufferViews"][a["bufferView"]]
        item = sizes[a["componentType"]] * ncomp[a["type"]]
        stride = v.get("byteStride", item)
        end = a.get("byteOffset", 0) + stride * (a["count"] - 1) + item
        assert end <= v["byteLength"], f"accessors[{i}] overruns its view"
        assert (v["byteOffset"] + a.get("byteOffset", 0)) % sizes[a["componentType"]] == 0, f"accessors[{i}] align"
    n_nodes = len(doc["nodes"])
    for anim in doc["animations"]:
        for s in anim["samplers"]:
            inp = doc["accessors"][s["input"]]
            assert inp["type"] == "SCALAR" and inp["componentType"] == 5126 and "min" in inp and "max" in inp
            out = doc["accessors"][s["output"]]
            assert out["count"] % inp["count"] == 0
        for c in anim["channels"]:
            assert 0 <= c["target"]["node"] < n_nodes and c["target"]["path"] in (
                "translation", "rotation", "scale", "weights")
            out = doc["accessors"][anim["samplers"][c["sampler"]]["output"]]
            want = {"translation": "VEC3", "rotation": "VEC4", "scale": "VEC3", "weights": "SCALAR"}
            assert out["type"] == want[c["target"]["path"]]
            if c["target"]["path"] == "rotation":
                q = np.frombuffer(blob, np.float32, out["count"] * 4,
                                  doc["bufferViews"][out["bufferView"]]["byteOffset"]).reshape(-1, 4)
                assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-5)
    return doc


def test_round_trip_gives_the_same_vertices(tmp_path):
    src = rigged_cylinder_glb(tmp_path / "c.glb")
    rig = load_rig(src, dtype=torch.float64)
    params = rig.default_params().expand(12, -1).clone()
    params[:, 3:12] += 0.4 * torch.randn(12, 9, dtype=torch.float64)
    params[:, 0] = torch.linspace(0, 0.5, 12)
    params[:, -1] = torch.linspace(0, 1, 12)
    out = save_animation(rig, tmp_path / "out.glb", params, fps=12, name="mine")
    doc = validate_glb(out)
    assert [a["name"] for a in doc["animations"]] == ["Bend", "mine"]
    back = load_rig(out, dtype=torch.float64)
    verts, _ = back.pose_from_animation("mine", fps=12)
    assert verts.vertices.shape[0] == 12
    assert torch.allclose(verts.vertices, rig.forward(params).vertices, atol=1e-5 * rig.diagonal)
    # the copied model is untouched: same bind pose and the original animation still plays
    assert torch.allclose(back.forward(back.default_params()).vertices, rig.forward(rig.default_params()).vertices)
    a, _ = back.pose_from_animation("Bend", fps=10)
    b, _ = rig.pose_from_animation("Bend", fps=10)
    assert torch.allclose(a.vertices, b.vertices)
    with pytest.raises(InputError, match="node 99 does not exist"):
        write_animated_gltf(src, tmp_path / "x.glb", [0.0, 1.0], rotation={99: np.zeros((2, 4))})
    assert not (tmp_path / "x.glb").exists()


def test_round_trip_on_real_models(shared_data, tmp_path):
    for name in ("CesiumMan.glb", "RobotExpressive.glb"):
        path = shared_data / "rigged" / name
        rig = load_rig(path, dtype=torch.float64)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RetargetWarning)
            params, verts = sample_animation(path, rig=rig, fps=6)
        out = save_animation(rig, tmp_path / name, params, fps=6)
        validate_glb(out)
        back, _ = load_rig(out, dtype=torch.float64).pose_from_animation("retargeted", fps=6)
        assert torch.allclose(back.vertices, verts, atol=1e-5 * rig.diagonal), name


def test_sample_pose_fps_and_defaults(tmp_path):
    src = rigged_cylinder_glb(tmp_path / "c.glb", duration=2.0)
    model = load_gltf(src)
    pose = sample_pose(model, "Bend", fps=10)
    assert len(pose.times) == 21 and pose.times[-1] == pytest.approx(2.0)
    assert pose.weights[4].shape == (21, 1)
    with pytest.raises(InputError, match="no animation named 'Walk'"):
        sample_pose(model, "Walk")
    with pytest.raises(InputError, match="fps"):
        sample_pose(model, 0, fps=0)
