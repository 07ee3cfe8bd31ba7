"""``task: motion_to_drawing`` end to end on a hand-written BVH and the synthetic character as a drawing
folder (no shared data: small and fast), and its bad input (CLI status 2, one ``error:`` line)."""
import json
import math
import pathlib

import numpy as np
import pytest
import yaml

from torchretarget.cli import main
from mocap_files import write_bvh, write_character

pytest.importorskip("torchretarget.mocap.mapping", reason="the joint mapping (issue 15 part 2, branch s5-15a) is "
                                                         "not merged yet")


def _config(tmp_path, **extra) -> pathlib.Path:
    write_bvh(tmp_path / "clip.bvh")
    if not (tmp_path / "drawing").exists():
        write_character(tmp_path / "drawing")
    cfg = {"task": "motion_to_drawing", "motion": {"bvh": "clip.bvh", "fps": None},
           "character": {"folder": "drawing", "mesh": {"max_edge": 24.0},
                         "render": {"png_frames": False, "spritesheet": False, "debug_overlay": False}},
           "run": {"progress": False}}
    for key, value in extra.items():
        cfg[key] = {**cfg.get(key, {}), **value}
    path = tmp_path / "mtd.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def test_bvh_clip_animates_the_drawing(tmp_path):
    cfg = _config(tmp_path)
    out = tmp_path / "run"
    assert main(["run", str(cfg), "--out", str(out)]) == 0
    for name in ("animation.gif", "animation.mp4", "side_by_side.gif", "retarget.npz", "metrics.json", "run.json"):
        assert (out / name).is_file(), name
    npz = np.load(out / "retarget.npz")
    names = list(npz["keypoint_names"])
    m = dict(zip(npz["mapping_character"], npz["mapping_bvh"]))
    assert m["left_elbow"] == "LeftForeArm" and m["right_knee"] == "RightLeg"
    assert npz["vertices"].shape[0] == 4 and npz["handle_positions"].shape == (4, len(names), 2)
    # the rendered mesh holds its handles where the projection put them
    v, hv, hp = npz["vertices"], npz["handle_vertices"], npz["handle_positions"]
    assert np.abs(v[:, hv] - hp).max() < 1e-6
    # frontal, absolute directions: the drawn upper arm points where the projected BVH segment does, the
    # left arm rising from hanging (down, +y in the image) to horizontal on the image's right (+x)
    i, p = names.index("left_elbow"), names.index("left_shoulder")
    d = hp[:, i] - hp[:, p]
    ang = np.degrees(np.arctan2(d[:, 1], d[:, 0]))
    assert ang[0] == pytest.approx(90.0, abs=1e-6) and ang[-1] == pytest.approx(0.0, abs=1e-6)
    # the root moves right (the performer's left) by the hip-height scale per 0.1 unit
    metrics = json.loads((out / "metrics.json").read_text())
    root = names.index("root")
    step = np.diff(hp[:, root, 0])
    assert np.allclose(step, 0.1 * metrics["scale_pixels_per_unit"])
    assert metrics["bone_length_ratio"]["min"] == pytest.approx(1.0) == metrics["bone_length_ratio"]["max"]
    assert len(metrics["flipped_triangles_per_frame"]) == 4 and metrics["fps"] == pytest.approx(30.0, rel=1e-4)
    assert metrics["mapping"]["left_shoulder"] == "LeftArm" and "solve_fps" in metrics["timings"]
    assert json.loads((out / "run.json").read_text())["task"] == "motion_to_drawing"


def test_resampling_and_frame_range(tmp_path):
    from torchretarget.io.bvh import load_bvh
    from torchretarget.mocap.clip import resample

    write_bvh(tmp_path / "clip.bvh", n_frames=9)
    bvh = load_bvh(tmp_path / "clip.bvh")
    P, fps = resample(bvh, 2, 8, 15.0)  # 30 fps -> 15: every other frame of 2..7
    assert fps == 15.0 and P.shape[0] == 3
    assert np.allclose(P, bvh.world_positions([2, 4, 6]))
    P, _ = resample(bvh, 0, None, 60.0)  # upsampled: midpoints between the frames
    assert np.allclose(P[1], 0.5 * (bvh.world_positions(0) + bvh.world_positions(1)))
    from torchretarget.core.errors import InputError
    with pytest.raises(InputError, match="motion.stop"):
        resample(bvh, 0, 20, None)


def _one_error_line(capsys, *needles):
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: "), err
    for n in needles:
        assert n in err, err


def test_bvh_that_does_not_parse_exits_2(tmp_path, capsys):
    cfg = _config(tmp_path)
    text = (tmp_path / "clip.bvh").read_text()
    (tmp_path / "clip.bvh").write_text(text[: text.index("MOTION") - 20])  # truncated in the hierarchy
    assert main(["run", str(cfg), "--out", str(tmp_path / "run")]) == 2
    _one_error_line(capsys, "clip.bvh")
    assert not (tmp_path / "run").exists()


def test_motion_lines_that_do_not_match_the_channels_exit_2(tmp_path, capsys):
    cfg = _config(tmp_path)
    lines = (tmp_path / "clip.bvh").read_text().splitlines()
    n = len(lines) - 2  # the second-to-last frame loses its last value
    lines[n] = lines[n].rsplit(" ", 1)[0]
    (tmp_path / "clip.bvh").write_text("\n".join(lines) + "\n")
    assert main(["run", str(cfg), "--out", str(tmp_path / "run")]) == 2
    _one_error_line(capsys, "clip.bvh", f"line {n + 1}:", "expected 48 values", "got '47 values'")
    assert not (tmp_path / "run").exists()


def test_mapping_naming_an_unknown_joint_exits_2(tmp_path, capsys):
    cfg = _config(tmp_path, motion={"bvh": "clip.bvh", "fps": None, "mapping": "map.yaml"})
    (tmp_path / "map.yaml").write_text("left_elbow: LeftElbowThatIsNot\n")
    assert main(["run", str(cfg), "--out", str(tmp_path / "run")]) == 2
    _one_error_line(capsys, "LeftElbowThatIsNot")
    (tmp_path / "map.yaml").write_text("tail: LeftArm\n")  # not a character joint
    assert main(["run", str(cfg), "--out", str(tmp_path / "run")]) == 2
    _one_error_line(capsys, "tail")


def test_projection_group_naming_an_unknown_joint_exits_2(tmp_path, capsys):
    cfg = _config(tmp_path, projection={"groups": [{"name": "arms", "joints": ["left_wing"]}]})
    assert main(["run", str(cfg), "--out", str(tmp_path / "run")]) == 2
    _one_error_line(capsys, "projection.groups[0].joints", "left_wing")
    assert main(["validate", str(_config(tmp_path, motion={"bvh": "gone.bvh"}))]) == 2
    _one_error_line(capsys, "motion.bvh")


def test_heading_pairs_follow_the_bvh_sides():
    from torchretarget.mocap.clip import heading_pairs

    bvh = ["Hips", "LeftUpLeg", "RightUpLeg", "LeftArm", "RightArm"]
    # a quadruped's trot: the front legs take the other side's BVH legs; both pairs give one heading pair
    names = ["root", "left_hip_b", "right_hip_b", "left_hip_f", "right_hip_f", "left_shoulder", "right_shoulder"]
    source = [0, 1, 2, 2, 1, 3, 4]
    assert heading_pairs(names, source, bvh) == ([1, 3], [2, 4])
    # unmapped or shared joints give no pair
    assert heading_pairs(["root", "left_hip", "right_hip"], [0, 1, -1], bvh) == ([], [])
    assert heading_pairs(["root", "left_hip", "right_hip"], [0, 1, 1], bvh) == ([], [])
