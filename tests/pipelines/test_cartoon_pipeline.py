"""`torchretarget run` on cartoon configs: outputs, bad input (status 2, nothing left), no overwrite."""
import json
import re

import imageio.v3 as iio
import numpy as np
import pytest
import yaml

from torchretarget.cli import main


def _write_cfg(tmp_path, data, name="c.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


SMALL = {"task": "cartoon", "source": {"synthetic": {"n_frames": 12, "width": 128, "height": 128}},
         "run": {"progress": False}}


def test_synthetic_run_writes_every_output(tmp_path, capsys):
    cfg = _write_cfg(tmp_path, SMALL)
    out = tmp_path / "run"
    assert main(["run", str(cfg), "--out", str(out)]) == 0
    cap = json.loads((out / "capture.json").read_text())
    assert len(cap["frames"]) == 12
    kp = np.asarray(cap["keypoints"])
    assert kp.shape == (12, len(cap["keypoint_names"]), 2)
    assert np.asarray(cap["confidence"]).shape == kp.shape[:2]
    assert len(list((out / "masks").glob("*.png"))) == 12
    gif = iio.imread(out / "overlay.gif")
    assert gif.shape[0] == 12
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["capture"]["ground_truth"]["mean_error_pct_of_diagonal"] < 2.0
    resolved = yaml.safe_load((out / "config.yaml").read_text())
    assert resolved["capture"]["contour"]["n_points"] == 150
    assert (out / "run.json").is_file() and (out / "run.log").is_file()
    assert "wrote" in capsys.readouterr().out


def test_set_overrides_reach_the_run(tmp_path):
    cfg = _write_cfg(tmp_path, SMALL)
    out = tmp_path / "run"
    assert main(["run", str(cfg), "--out", str(out), "--set", "capture.contour.n_points=100",
                 "--set", "output.overlay=false"]) == 0
    assert yaml.safe_load((out / "config.yaml").read_text())["capture"]["contour"]["n_points"] == 100
    assert not (out / "overlay.gif").exists()


def test_a_run_never_overwrites_a_previous_one(tmp_path, capsys):
    cfg = _write_cfg(tmp_path, SMALL)
    out = tmp_path / "run"
    assert main(["run", str(cfg), "--out", str(out), "--set", "output.overlay=false"]) == 0
    before = (out / "capture.json").read_bytes()
    capsys.readouterr()
    assert main(["run", str(cfg), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "already exists" in err and "Traceback" not in err
    assert (out / "capture.json").read_bytes() == before


def test_validate_prints_the_resolved_config(tmp_path, capsys):
    cfg = _write_cfg(tmp_path, SMALL)
    assert main(["validate", str(cfg)]) == 0
    printed = yaml.safe_load(capsys.readouterr().out)
    assert printed["capture"]["shape_context"]["n_angular"] >= 1


def _frames_dir(tmp_path, masks, sizes=None):
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, m in enumerate(masks):
        img = np.zeros(m.shape + (4,), np.uint8)
        img[m] = (200, 60, 40, 255)
        iio.imwrite(folder / f"f{i:02d}.png", img)
    return folder


def _disc(h=96, w=96, cx=48, cy=48, r=28):
    yy, xx = np.mgrid[:h, :w]
    return (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r


@pytest.mark.parametrize("case, fragment", [
    ("unknown_key", "capture.contor"),
    ("missing_frames", "missing_folder"),
    ("sizes", "f01.png"),
    ("empty", "f01.png"),
    ("blobs", "f00.png"),
    ("outside", "far_away"),
    ("too_many_points", "n_points"),
    ("no_keypoints", "source.keypoints"),
])
def test_bad_input_exits_2_without_traceback_or_output(tmp_path, capsys, case, fragment):
    data = {"task": "cartoon", "run": {"progress": False},
            "source": {"frames": "frames", "keypoints": {"centre": [48, 48]}}}
    masks = [_disc(), _disc(cx=50)]
    if case == "unknown_key":
        data["capture"] = {"contor": {}}
    elif case == "missing_frames":
        data["source"]["frames"] = "missing_folder"
    elif case == "sizes":
        masks = [_disc(), _disc(h=100)]
    elif case == "empty":
        masks = [_disc(), np.zeros((96, 96), bool)]
    elif case == "blobs":
        two = _disc(cx=24, r=14) | _disc(cx=72, r=14)
        masks = [two, two]
        data["source"]["keypoints"] = {"centre": [24, 48]}
    elif case == "outside":
        data["source"]["keypoints"] = {"centre": [48, 48], "far_away": [2, 2]}
    elif case == "too_many_points":
        masks = [_disc(r=3), _disc(r=3, cx=49)]
        data["capture"] = {"contour": {"n_points": 400}}
    elif case == "no_keypoints":
        data["source"]["keypoints"] = {}
    if case != "missing_frames":
        _frames_dir(tmp_path, masks)
    cfg = _write_cfg(tmp_path, data)
    out = tmp_path / "out"
    assert main(["run", str(cfg), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and "Traceback" not in err
    assert fragment in err, err
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]


def test_interrupt_removes_partial_output(tmp_path, monkeypatch, capsys):
    import torchretarget.pipelines.cartoon as cartoon

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(cartoon, "capture_metrics", boom)
    cfg = _write_cfg(tmp_path, SMALL)
    out = tmp_path / "run"
    assert main(["run", str(cfg), "--out", str(out)]) == 130
    assert not out.exists() and list(tmp_path.iterdir()) == [cfg]


def test_demo_runs_on_builtin_data(tmp_path):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--set", "source.synthetic.n_frames=6",
                 "--set", "source.synthetic.width=96", "--set", "source.synthetic.height=96",
                 "--set", "run.progress=false"]) == 0
    assert (out / "capture.json").is_file() and (out / "overlay.gif").is_file()


def test_example_configs_run_on_real_data(tmp_path, shared_data):
    import pathlib
    root = pathlib.Path(__file__).resolve().parents[2] / "configs"
    for name in ("cartoon_kenney_walk.yaml", "cartoon_muybridge_horse.yaml"):
        out = tmp_path / name
        assert main(["run", str(root / name), "--out", str(out), "--set", "run.progress=false"]) == 0
        cap = json.loads((out / "capture.json").read_text())
        assert np.isfinite(np.asarray(cap["keypoints"])).all()


def _frames_folder(folder, kind):
    """Three 64x64 frames, a dark disc on white; frame 1 spoiled as ``kind`` asks."""
    from PIL import Image
    folder.mkdir()
    yy, xx = np.mgrid[:64, :64]
    rng = np.random.default_rng(0)
    for f in range(3):
        img = np.ones((64, 64, 3))
        disc = (xx - 24 - 2 * f) ** 2 + (yy - 32) ** 2 <= 100
        if f == 1 and kind == "two":
            disc = ((xx - 16) ** 2 + (yy - 32) ** 2 <= 64) | ((xx - 46) ** 2 + (yy - 32) ** 2 <= 64)
        if f == 1 and kind == "scattered":
            disc = np.zeros_like(disc)
            disc[rng.integers(0, 64, 12), rng.integers(0, 64, 12)] = True
            from scipy import ndimage
            disc = ndimage.binary_dilation(disc, iterations=2)  # 12 specks of ~13 px: no character
        img[disc] = 0.1
        Image.fromarray((img * 255).astype(np.uint8)).save(folder / f"f{f}.png")


@pytest.mark.parametrize("kind, keypoint, fragment", [
    ("two", [24, 32], "frame f1.png: two equally large candidate characters"),
    ("scattered", [24, 32], "frame f1.png: no character found: the foreground is"),
    ("none", [50, 32], "px off"),
])
def test_bad_clips_exit_2_with_one_error_line(tmp_path, capsys, kind, keypoint, fragment):
    import yaml
    from torchretarget.cli import main
    _frames_folder(tmp_path / "frames", kind)
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump({"task": "cartoon", "run": {"progress": False},
                                   "source": {"frames": "frames", "keypoints": {"centre": keypoint}},
                                   "capture": {"contour": {"n_points": 40}}}))
    assert main(["run", str(cfg), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and fragment in err and len(err.splitlines()) == 1, err
    if kind == "two":  # both candidates named by size and position (discs of radius 8 at x 16 and 46, y 32)
        assert re.search(r"\(\d+ and \d+ pixels, at \(16, 32\) and \(46, 32\)", err), err
    assert not (tmp_path / "run").exists()


# the synthetic character's bones (synthetic/cartoon.py draws its limbs between these joints)
SYNTH_SKELETON = {"pelvis": None, "neck": "pelvis", "head": "neck", "l_shoulder": "neck", "l_elbow": "l_shoulder",
                  "l_hand": "l_elbow", "r_shoulder": "neck", "r_elbow": "r_shoulder", "r_hand": "r_elbow",
                  "l_hip": "pelvis", "l_knee": "l_hip", "l_foot": "l_knee", "r_hip": "pelvis", "r_knee": "r_hip",
                  "r_foot": "r_knee"}


def _bone_spread(out):
    """Largest relative change of a bone's length from frame 0 over the tracked clip."""
    cap = json.loads((out / "capture.json").read_text())
    kp, names = np.asarray(cap["keypoints"]), cap["keypoint_names"]
    worst = 0.0
    for child, parent in SYNTH_SKELETON.items():
        if parent is None:
            continue
        length = np.linalg.norm(kp[:, names.index(child)] - kp[:, names.index(parent)], axis=-1)
        worst = max(worst, float(np.abs(length / length[0] - 1).max()))
    return worst


def test_source_skeleton_holds_the_tracked_bones(tmp_path):
    """source.skeleton reaches the tracker: bone lengths change far less than without it (the prior's few
    projection sweeps and the keep-inside step leave it approximate, so no exact bound)."""
    free = tmp_path / "free"
    assert main(["run", str(_write_cfg(tmp_path, SMALL)), "--out", str(free)]) == 0
    held = tmp_path / "held"
    data = {**SMALL, "source": {**SMALL["source"], "skeleton": SYNTH_SKELETON},
            "capture": {"tracking": {"bone_tolerance": 0.05}}}
    assert main(["run", str(_write_cfg(tmp_path, data, "h.yaml")), "--out", str(held)]) == 0
    spread_free, spread_held = _bone_spread(free), _bone_spread(held)
    assert spread_held < 0.5 * spread_free
    err = [json.loads((o / "metrics.json").read_text())["capture"]["ground_truth"]["mean_error_pct_of_diagonal"]
           for o in (free, held)]
    assert err[1] <= err[0] * 1.05  # the true bones keep their lengths: holding them must not cost accuracy


def test_source_skeleton_naming_an_unknown_key_point_exits_2(tmp_path, capsys):
    data = {**SMALL, "source": {**SMALL["source"], "skeleton": {**SYNTH_SKELETON, "tail": "pelvis"}}}
    out = tmp_path / "run"
    assert main(["run", str(_write_cfg(tmp_path, data)), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "source.skeleton" in err and "tail" in err and "Traceback" not in err
    assert not out.exists()
