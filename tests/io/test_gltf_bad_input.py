"""Broken glTF files: a clear InputError naming the channel, accessor or skin, and CLI status 2."""
import json
import pathlib
import struct

import numpy as np
import pytest

from gltf_reference import feature_gltf, write_glb
from torchretarget.cli import main
from torchretarget.core.errors import InputError
from torchretarget.io.gltf import load_gltf

CONFIGS = pathlib.Path(__file__).resolve().parents[2] / "configs"


def _split(path):
    data = path.read_bytes()
    length = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + length])
    blob = bytearray(data[20 + length + 8:])
    return doc, blob


def _offset(doc, accessor):
    acc = doc["accessors"][accessor]
    return doc["bufferViews"][acc["bufferView"]].get("byteOffset", 0) + acc.get("byteOffset", 0)


def _broken(tmp_path, how):
    doc, blob = _split(feature_gltf(tmp_path / "ok.glb"))
    anim = doc["animations"][0]
    step = anim["samplers"][1]  # STEP translation of 'Upper' (channels[1])
    if how == "counts":
        doc["accessors"][step["output"]]["count"] = 3  # 4 keyframes, 3 values
    elif how == "nan":
        struct.pack_into("<f", blob, _offset(doc, step["output"]) + 4, float("nan"))
    elif how == "inf":
        struct.pack_into("<f", blob, _offset(doc, step["input"]) + 8, float("inf"))
    elif how == "past_buffer":
        pos = doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]
        doc["accessors"][pos]["count"] = 5000
    elif how == "ibm_missing":
        doc["skins"][0]["inverseBindMatrices"] = 99
    elif how == "ibm_short":
        doc["accessors"][doc["skins"][0]["inverseBindMatrices"]]["count"] = 1
    elif how == "ibm_singular":
        off = _offset(doc, doc["skins"][0]["inverseBindMatrices"]) + 64  # the second joint's matrix
        blob[off:off + 48] = np.zeros(12, np.float32).tobytes()
    return write_glb(tmp_path / f"{how}.glb", doc, blob)


@pytest.mark.parametrize("how, words", [
    ("counts", ["channels[1]", "'Upper' translation", "expected 4 output values", "got 3"]),
    ("nan", ["channels[1]", "'Upper' translation", "accessors[", "NaN"]),
    ("inf", ["channels[0]", "'Upper' rotation", "accessors[", "infinite"]),
    ("past_buffer", ["accessors[", "beyond bufferViews"]),
    ("ibm_missing", ["skins[0].inverseBindMatrices", "accessor 99 does not exist"]),
    ("ibm_short", ["skins[0].inverseBindMatrices", "expected 2 MAT4", "(1, 4, 4)"]),
    ("ibm_singular", ["skins[0].inverseBindMatrices", "joint 'Upper'", "singular"]),
])
def test_broken_file_raises_a_named_error(tmp_path, how, words):
    path = _broken(tmp_path, how)
    with pytest.raises(InputError) as info:
        load_gltf(path)
    msg = str(info.value)
    assert str(path) in msg
    for w in words:
        assert w in msg, (w, msg)


@pytest.mark.parametrize("how", ["counts", "nan", "ibm_singular"])
def test_cli_exits_2_with_one_error_line(tmp_path, capsys, how):
    path = _broken(tmp_path, how)
    status = main(["run", str(CONFIGS / "rig_recovery_synthetic.yaml"), "--out", str(tmp_path / "run"),
                   "--set", f"model.path={path}", "--set", "run.progress=false"])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2
    assert err[-1].startswith("error: ") and str(path) in err[-1]
    assert not (tmp_path / "run").exists()
