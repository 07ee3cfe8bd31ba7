"""``torchretarget refine RUN_DIR --key ...``: a new run folder, the old one untouched, bad input refused."""
import hashlib
import json
import pathlib

import numpy as np
import pytest

from torchretarget.cli import main
from torchretarget.pipelines.refine import default_refined_dir, refine_run
from torchretarget.core.errors import RetargetError, RetargetWarning
from torchretarget.rig import load_rig

CONFIGS = pathlib.Path(__file__).resolve().parents[2] / "configs"
NAME = "Middle.rz"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("refine_runs") / "syn"
    assert main(["run", str(CONFIGS / "rig_recovery_synthetic.yaml"), "--out", str(out),
                 "--set", "desired.step=3", "--set", "desired.stop=60", "--set", "run.progress=false"]) == 0
    return out


def _hashes(folder: pathlib.Path) -> dict:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _siblings(folder: pathlib.Path) -> list:
    return sorted(p.name for p in folder.parent.iterdir())


def test_refine_writes_a_new_run_and_keeps_the_old(run_dir):
    before = _hashes(run_dir)
    old = json.loads((run_dir / "rig_params.json").read_text())
    values = np.array(old["values"])
    i = old["names"].index(NAME)
    target = float(values[6, i]) + 0.25
    assert main(["refine", str(run_dir), "--key", f"6:{NAME}={target}", "--no-progress"]) == 0
    new = run_dir.parent / "syn-refined-1"
    assert _hashes(run_dir) == before  # every file of the earlier run, byte for byte
    for name in ("rig_params.json", "recovered.npz", "retargeted.glb", "metrics.json", "refined_curves.png",
                 "param_curves.png", "config.yaml", "run.json", "model.glb", "before_after.gif"):
        assert (new / name).is_file(), name
    import imageio.v3 as iio

    gif = iio.imread(new / "before_after.gif")  # before | after, one frame per recovered frame
    assert gif.shape[0] == values.shape[0] and gif.shape[2] == 2 * 256 + 4
    silhouette = gif.min(-1) < 250  # not the white background
    left, right = silhouette[..., :256], silhouette[..., 260:]
    assert (left[0] == right[0]).all()  # frame 0 is a kept keyframe: the same silhouette
    assert (left[6] != right[6]).sum() > 20  # the edited frame 6 moved
    refined = np.array(json.loads((new / "rig_params.json").read_text())["values"])
    assert refined[6, i] == pytest.approx(target, abs=1e-5)
    metrics = json.loads((new / "metrics.json").read_text())
    rec = metrics["refinement"]
    assert rec["keyframes"] == [0, 6] and rec["edited"] == [6]
    assert rec["recomputed"] == [f for f in range(1, 20) if f != 6]
    assert rec["vertex_error"]["max_relative"] < 0.01
    assert np.abs(refined[1:6, i] - values[1:6, i]).min() > 1e-3  # backward propagation reached frame 1
    # the glb plays the refined parameters back
    back = load_rig(new / "retargeted.glb")
    npz = np.load(new / "recovered.npz")
    verts, _ = back.pose_from_animation("recovered", fps=json.loads((new / "rig_params.json").read_text())["fps"])
    assert np.abs(verts.vertices.numpy() - npz["vertices"]).max() < 1e-3 * back.diagonal
    # refining the refined run keeps its keyframe 6 exact and names the next sibling
    assert default_refined_dir(new) == run_dir.parent / "syn-refined-2"
    out2, _ = refine_run(new, [f"12:{NAME}=0.1"], progress=False)
    assert out2 == run_dir.parent / "syn-refined-2"
    again = np.array(json.loads((out2 / "rig_params.json").read_text())["values"])
    assert again[6, i] == pytest.approx(target, abs=1e-5) and again[12, i] == pytest.approx(0.1, abs=1e-5)
    rec2 = json.loads((out2 / "metrics.json").read_text())["refinement"]
    assert rec2["keyframes"] == [0, 6, 12] and rec2["recomputed"] == [f for f in range(7, 20) if f != 12]
    np.testing.assert_array_equal(again[:7], refined[:7])  # the span before the earlier keyframe is untouched


@pytest.mark.parametrize("key, message", [
    ("6:Midle.rz=0.1", "no parameter named 'Midle.rz'"),
    ("99:Middle.rz=0.1", "frame 99 is out of range: the clip has 20 frames"),
    ("6:Cylinder.morph.Bulge=3", "outside the parameter's bounds"),
    ("6:Middle.rz", "expected FRAME:PARAM=VALUE"),
    ("2.5:Middle.rz=0.1", "frame '2.5' is not an integer frame index"),
])
def test_bad_keys_give_status_2_and_no_folder(run_dir, key, message, capsys):
    before = _siblings(run_dir)
    assert main(["refine", str(run_dir), "--key", key, "--no-progress", "--out",
                 str(run_dir.parent / "bad")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err and err.count("\n") == 1
    assert _siblings(run_dir) == before


def test_not_a_run_folder(tmp_path, capsys):
    (tmp_path / "notrun").mkdir()
    (tmp_path / "notrun" / "something.txt").write_text("x")
    before = _siblings(tmp_path / "notrun")
    assert main(["refine", str(tmp_path / "notrun"), "--key", "1:Middle.rz=0.1"]) == 2
    assert "not a run folder" in capsys.readouterr().err
    assert main(["refine", str(tmp_path / "missing"), "--key", "1:Middle.rz=0.1"]) == 2
    assert "no such run folder" in capsys.readouterr().err
    assert _siblings(tmp_path / "notrun") == before


@pytest.fixture(scope="module")
def retarget_dir(tmp_path_factory):
    from torchretarget.synthetic.rig import rigged_cylinder_glb
    root = tmp_path_factory.mktemp("refine_retarget")
    rigged_cylinder_glb(root / "src.glb")
    rigged_cylinder_glb(root / "tgt.glb", rings=17, sides=12, seed=1)
    (root / "rr.yaml").write_text("task: rig_retarget\nname: cyl\nsource: {path: src.glb, fps: 10, stop: 14}\n"
                                  "target: {path: tgt.glb}\noutput: {gif: false}\nrun: {progress: false}\n")
    out = root / "cyl"
    assert main(["run", str(root / "rr.yaml"), "--out", str(out)]) == 0
    return out


@pytest.mark.parametrize("mode", ["rig", "transfer"])
def test_rig_retarget_run_both_propagations(retarget_dir, mode):
    before = _hashes(retarget_dir)
    old = np.array(json.loads((retarget_dir / "rig_params.json").read_text())["values"])
    i = json.loads((retarget_dir / "rig_params.json").read_text())["names"].index(NAME)
    out = retarget_dir.parent / f"cyl-{mode}"
    assert main(["refine", str(retarget_dir), "--key", f"5:{NAME}={old[5, i] + 0.2}", "--key",
                 f"10:{NAME}={old[10, i] - 0.2}", "--out", str(out), "--propagate", mode, "--no-progress"]) == 0
    assert _hashes(retarget_dir) == before
    new = np.array(json.loads((out / "rig_params.json").read_text())["values"])
    assert new[5, i] == pytest.approx(old[5, i] + 0.2, abs=1e-5)
    assert new[10, i] == pytest.approx(old[10, i] - 0.2, abs=1e-5)
    np.testing.assert_array_equal(new[0], old[0])
    rec = json.loads((out / "metrics.json").read_text())["refinement"]
    assert rec["propagate"] == mode and rec["keyframes"] == [0, 5, 10]
    assert rec["recomputed"] == [f for f in range(1, 14) if f not in (5, 10)]
    change = new[:, i] - old[:, i]
    assert change[6] > change[9]  # between the edits the nearer one weighs more
    tr = np.load(out / "transfer.npz")
    assert set(tr.files) == set(np.load(retarget_dir / "transfer.npz").files)
    if mode == "transfer":
        assert rec["transfer"]["recomputed"] == rec["recomputed"]
    for name in ("retargeted.glb", "refined_curves.png", "param_curves.png"):
        assert (out / name).is_file()


def test_transfer_propagation_needs_a_retarget_run(run_dir, capsys):
    before = _siblings(run_dir)
    assert main(["refine", str(run_dir), "--key", "3:Middle.rz=0.1", "--propagate", "transfer"]) == 2
    assert "needs a rig_retarget run" in capsys.readouterr().err
    assert _siblings(run_dir) == before


def test_existing_output_folder_is_refused(run_dir, tmp_path, capsys):
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "keep.txt").write_text("mine")
    assert main(["refine", str(run_dir), "--key", "3:Middle.rz=0.1", "--out", str(taken), "--no-progress"]) == 2
    assert "already exists" in capsys.readouterr().err
    assert sorted(p.name for p in taken.iterdir()) == ["keep.txt"] and (taken / "keep.txt").read_text() == "mine"
    assert not [p for p in tmp_path.iterdir() if "partial" in p.name]


def test_keys_file_gives_the_same_refinement_as_key_flags(run_dir, tmp_path):
    old = json.loads((run_dir / "rig_params.json").read_text())
    i = old["names"].index(NAME)
    target = float(np.array(old["values"])[6, i]) + 0.25
    (tmp_path / "edits.yaml").write_text(f"# frame: {{parameter: value}}\n6: {{{NAME}: {target!r}}}\n")
    assert main(["refine", str(run_dir), "--keys", str(tmp_path / "edits.yaml"), "--no-progress",
                 "--out", str(tmp_path / "from_file")]) == 0
    assert main(["refine", str(run_dir), "--key", f"6:{NAME}={target!r}", "--no-progress",
                 "--out", str(tmp_path / "from_flag")]) == 0
    a = json.loads((tmp_path / "from_file" / "rig_params.json").read_text())["values"]
    b = json.loads((tmp_path / "from_flag" / "rig_params.json").read_text())["values"]
    assert np.array_equal(np.array(a), np.array(b))


@pytest.mark.parametrize("text, message", [
    (None, "no such keys file"),
    ("- 1\n- 2\n", "expected a mapping FRAME: {NAME: VALUE}, got list"),
    ("six: {Middle.rz: 0.1}\n", "frame 'six': expected a 0-based frame number"),
    ("6: 0.1\n", "frame 6: expected a mapping {NAME: VALUE}"),
    ("6: {Middle.rz: fast}\n", "frame 6, Middle.rz: expected a number (rig parameter) or [x, y] (key-point)"),
    ("6: {Midle.rz: 0.1}\n", "edits.yaml:1: key[6]: the rig has no parameter named 'Midle.rz'"),
    ("6: {Middle.rz: 0.1}\n99: {Middle.rz: 0.1}\n", "edits.yaml:2: key: frame 99 is out of range"),
    ("2.5: {Middle.rz: 0.1}\n", "edits.yaml:1: frame 2.5 is not an integer frame index"),
    ("6: [\n", "cannot read the keys file"),
])
def test_bad_keys_file_gives_status_2_naming_it(run_dir, tmp_path, capsys, text, message):
    path = tmp_path / "edits.yaml"
    if text is not None:
        path.write_text(text)
    before = _siblings(run_dir)
    assert main(["refine", str(run_dir), "--keys", str(path), "--no-progress", "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err
    assert str(path) in err and not (tmp_path / "bad").exists()
    assert _siblings(run_dir) == before


def test_refine_without_edits_is_refused(run_dir, capsys):
    assert main(["refine", str(run_dir), "--no-progress"]) == 2
    assert "expected edits, got none" in capsys.readouterr().err


def test_refine_solves_with_the_runs_typed_config(run_dir, tmp_path, monkeypatch):
    """The run's recovery settings (not a second copy of the defaults) reach the span solves."""
    import shutil

    import yaml

    import torchretarget.pipelines.refine as refine_mod

    run = tmp_path / "edited"
    shutil.copytree(run_dir, run)
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    cfg["recovery"].update(wu=123.0, ws=0.25, max_iter=7, tolerance=0.5, history_size=3)
    (run / "config.yaml").write_text(yaml.safe_dump(cfg))
    seen = {}

    class Stop(Exception):
        pass

    def spy(*args, **kwargs):
        seen.update(kwargs)
        raise Stop

    monkeypatch.setattr(refine_mod, "refine_rig_params", spy)
    with pytest.raises(Stop):
        refine_run(run, ["3:Middle.rz=0.1"], out=tmp_path / "out")
    assert {k: seen[k] for k in ("wu", "ws", "max_iter", "tolerance", "history_size")} == \
        dict(wu=123.0, ws=0.25, max_iter=7, tolerance=0.5, history_size=3)
    assert not (tmp_path / "out").exists()
    cfg["recovery"]["wu"] = "heavy"  # the typed loader refuses what the schema refuses, naming the file
    (run / "config.yaml").write_text(yaml.safe_dump(cfg))
    with pytest.raises(RetargetError, match=r"config\.yaml: recovery\.wu: expected"):
        refine_run(run, ["3:Middle.rz=0.1"], out=tmp_path / "out")


def test_refinement_warnings_are_recorded_like_a_runs(run_dir, tmp_path):
    """A warning raised while refining lands in run.json (as execute() records them), not ``warnings: []``."""
    import shutil

    import yaml

    run = tmp_path / "diag"
    shutil.copytree(run_dir, run)
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    cfg["recovery"]["precondition"] = "diagonal"
    (run / "config.yaml").write_text(yaml.safe_dump(cfg))
    with pytest.warns(RetargetWarning, match="precondition='diagonal'"):
        out, _ = refine_run(run, ["3:Middle.rz=0.1"], out=tmp_path / "out")
    record = json.loads((out / "run.json").read_text())
    assert any("precondition='diagonal'" in w for w in record["warnings"])
