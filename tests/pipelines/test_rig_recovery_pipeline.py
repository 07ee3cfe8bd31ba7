"""``task: rig_recovery`` through the CLI: outputs, mesh-sequence input, bad input (status 2, nothing left)."""
import json
import pathlib

import numpy as np
import pytest
import torch

from torchretarget.cli import main
from torchretarget.config import load_config
from torchretarget.io.mesh import write_obj
from torchretarget.rig import load_rig, sample_animation
from torchretarget.synthetic.rig import rigged_cylinder_glb

CONFIGS = pathlib.Path(__file__).resolve().parents[2] / "configs"


def _leftovers(folder: pathlib.Path) -> list:
    return [p.name for p in folder.iterdir() if p.name.startswith(".") and "partial" in p.name]


def test_synthetic_config_writes_every_output(tmp_path):
    out = tmp_path / "run"
    assert main(["run", str(CONFIGS / "rig_recovery_synthetic.yaml"), "--out", str(out),
                 "--set", "desired.step=2", "--set", "run.progress=false"]) == 0
    for name in ("rig_params.json", "recovered.npz", "retargeted.glb", "metrics.json", "param_curves.png",
                 "config.yaml", "run.json", "model.glb"):
        assert (out / name).is_file(), name
    params = json.loads((out / "rig_params.json").read_text())
    values = np.array(params["values"])
    assert values.shape == (31, len(params["names"])) and params["fps"] == 15.0
    rec = np.load(out / "recovered.npz")
    assert rec["vertices"].shape == (31, 130, 3) and rec["faces"].shape[1] == 3
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["vertex_error"]["max_relative"] < 0.005
    assert metrics["bone_length_error"]["max_relative"] < 0.005
    assert metrics["param_jitter"]["mean_second_difference"] >= 0
    assert (out / "param_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the written animation plays back the recovered meshes
    back = load_rig(out / "retargeted.glb")
    verts, _ = back.pose_from_animation("recovered", fps=15)
    assert np.abs(verts.vertices.numpy() - rec["vertices"]).max() < 1e-4 * back.diagonal


def test_mesh_sequence_input_and_solved_first_frame(tmp_path):
    model = rigged_cylinder_glb(tmp_path / "model.glb")
    rig = load_rig(model)
    _, verts = sample_animation(model, rig=rig, fps=10)
    (tmp_path / "poses").mkdir()
    for f in range(6):
        write_obj(tmp_path / "poses" / f"pose-{f}.obj", verts[f], rig.faces)
    cfg = tmp_path / "c.yaml"
    cfg.write_text("task: rig_recovery\nname: seq\nmodel: {path: model.glb}\n"
                   "desired: {meshes: poses/pose-*.obj, fps: 10}\nrun: {progress: false}\n")
    out = tmp_path / "run"
    assert main(["run", str(cfg), "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["first_frame"] == "solve" and metrics["frames"] == 6
    assert metrics["vertex_error"]["max_relative"] < 0.005


def test_another_gltf_as_source_in_clip_mode(tmp_path):
    import shutil
    model = rigged_cylinder_glb(tmp_path / "model.glb")
    shutil.copy(model, tmp_path / "performance.glb")  # another file: evaluated as an external source
    cfg = tmp_path / "c.yaml"
    cfg.write_text("task: rig_recovery\nmodel: {path: model.glb}\n"
                   "desired: {animation_file: performance.glb, animation: Bend, fps: 10, stop: 8}\n"
                   "recovery: {mode: clip}\noutput: {glb: false, curves: false}\nrun: {progress: false}\n")
    out = tmp_path / "run"
    assert main(["run", str(cfg), "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["first_frame"] == "solve" and metrics["frames"] == 8
    assert metrics["vertex_error"]["max_relative"] < 0.005
    assert not (out / "retargeted.glb").exists() and not (out / "param_curves.png").exists()


def _bad_cases(tmp_path):
    model = rigged_cylinder_glb(tmp_path / "model.glb")
    rig = load_rig(model)
    (tmp_path / "few").mkdir()
    v = torch.rand(20, 3)
    write_obj(tmp_path / "few" / "a.obj", v, torch.tensor([[0, 1, 2]]))
    (tmp_path / "rig.yaml").write_text("controllers:\n  - {type: fk, joint: Elbow}\n")
    from torchretarget.io.gltf import read_glb_raw, write_glb
    doc, blob = read_glb_raw(model)
    doc["nodes"][4].pop("skin")
    doc.pop("skins")
    write_glb(tmp_path / "noskin.glb", doc, blob)
    doc, blob = read_glb_raw(model)
    doc["accessors"][0]["count"] = 10 ** 6
    write_glb(tmp_path / "broken.glb", doc, blob)
    assert rig.n_vertices == 130
    head = "task: rig_recovery\nrun: {progress: false}\n"
    return [
        (head + "model: {path: model.glb, controllers: rig.yaml}\n", "Elbow"),
        (head + "model: {path: model.glb}\ndesired: {meshes: few}\n", "expected 130 vertices"),
        (head + "model: {path: noskin.glb}\n", "no skinned mesh"),
        (head + "model: {path: broken.glb}\n", "broken.glb: accessors[0]"),
        (head + "model: {path: model.glb}\nrecovery: {wu: -1}\n", "recovery.wu"),
        (head + "model: {path: model.glb}\nrecovery: {solver: bfgs}\n", "recovery.solver: unknown key"),
        (head + "model: {path: model.glb}\nfirst_frame: {values: {Knee.rx: 1.0}}\n", "first_frame.values.Knee.rx"),
        (head + "model: {path: model.glb}\nrecovery: {solve: [Knee]}\n", "solve: 'Knee'"),
        (head + "model: {path: model.glb}\ndesired: {start: 5, stop: 3}\n", "desired.stop"),
        (head + "model: {path: https://example.com/m.glb}\n", "URL"),
        (head + "model: {path: missing.glb}\n", "not found"),
    ]


def test_bad_input_exits_2_and_leaves_nothing(tmp_path, capsys):
    for i, (text, fragment) in enumerate(_bad_cases(tmp_path)):
        cfg = tmp_path / f"bad{i}.yaml"
        cfg.write_text(text)
        out = tmp_path / f"out{i}"
        assert main(["run", str(cfg), "--out", str(out)]) == 2, text
        err = capsys.readouterr().err
        assert fragment in err, (text, err)
        assert not out.exists() and not _leftovers(tmp_path), text


def test_cesiumman_config(shared_data, tmp_path):
    cfg = load_config(CONFIGS / "rig_recovery_cesiumman.yaml")
    assert cfg.model.path.is_file() and cfg.recovery.wu == 5000.0 and cfg.recovery.ws == 0.01
    out = tmp_path / "run"
    assert main(["run", str(CONFIGS / "rig_recovery_cesiumman.yaml"), "--out", str(out),
                 "--set", "desired.stop=20", "--set", "desired.step=2", "--set", "run.progress=false"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    # the default rig has every channel of the walk: 60 FK and root translation, + 6 translated, 2 scaled joints
    assert metrics["frames"] == 10 and metrics["parameters"] == 84 and metrics["first_frame"] == "animation"
    assert metrics["vertex_error"]["max_relative"] < 0.005


def test_param_curves_png_and_bad_shapes(tmp_path):
    from torchretarget.core.errors import InputError
    from torchretarget.render.curves import plot_param_curves
    values = np.stack([np.sin(np.linspace(0, 3, 20)), np.linspace(0, 1, 20), np.zeros(20)], 1)
    path = plot_param_curves(tmp_path / "c.png", ["a", "b", "c"], values, 30, before=values * 0.9, keyframes=[0, 10],
                             title="t")
    import imageio.v3 as iio
    img = iio.imread(path)
    assert img.ndim == 3 and img.shape[0] > 50 and img.std() > 1  # something was drawn
    with pytest.raises(InputError, match="values: expected shape"):
        plot_param_curves(tmp_path / "d.png", ["a", "b"], values, 30)
    with pytest.raises(InputError, match="before"):
        plot_param_curves(tmp_path / "d.png", ["a", "b", "c"], values, 30, before=values[:5])
    assert not (tmp_path / "d.png").exists()
