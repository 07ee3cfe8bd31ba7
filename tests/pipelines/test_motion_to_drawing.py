"""``task: motion_to_drawing`` end to end on a hand-written BVH and the synthetic character as a drawing
folder (no shared data: small and fast), and its bad input (CLI status 2, one ``error:`` line)."""
import json
import math
import pathlib

import imageio.v3 as iio
import numpy as np
import pytest
import yaml

from torchretarget.cli import main

pytest.importorskip("torchretarget.mocap.mapping", reason="the joint mapping (issue 15 part 2, branch s5-15a) is "
                                                         "not merged yet")

# the synthetic character's joints under AnimatedDrawings' names
_RENAME = {"pelvis": "root", "neck": "torso", "head": "neck", "l_shoulder": "left_shoulder", "l_elbow": "left_elbow",
           "l_hand": "left_hand", "r_shoulder": "right_shoulder", "r_elbow": "right_elbow", "r_hand": "right_hand",
           "l_hip": "left_hip", "l_knee": "left_knee", "l_foot": "left_foot", "r_hip": "right_hip",
           "r_knee": "right_knee", "r_foot": "right_foot"}
_PARENT = {"root": None, "torso": "root", "neck": "torso", "left_shoulder": "torso", "left_elbow": "left_shoulder",
           "left_hand": "left_elbow", "right_shoulder": "torso", "right_elbow": "right_shoulder",
           "right_hand": "right_elbow", "left_hip": "root", "left_knee": "left_hip", "left_foot": "left_knee",
           "right_hip": "root", "right_knee": "right_hip", "right_foot": "right_knee"}


def _joint(name, offset, children, indent, end=None):
    pad = "  " * indent
    out = [f"{pad}JOINT {name}", f"{pad}{{", f"{pad}  OFFSET {offset[0]} {offset[1]} {offset[2]}",
           f"{pad}  CHANNELS 3 Zrotation Xrotation Yrotation"]
    for c in children:
        out += c(indent + 1)
    if end is not None:
        out += [f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET {end[0]} {end[1]} {end[2]}", f"{pad}  }}"]
    return out + [f"{pad}}}"]


def _chain(names, offsets, end):
    """Nested joints ``names[0] > names[1] > ...``, the last with an end site."""
    def build(i):
        return lambda indent: _joint(names[i], offsets[i], [build(i + 1)] if i + 1 < len(names) else [], indent,
                                     end if i + 1 == len(names) else None)
    return build(0)


# channel order of the file: Hips 6 (position, ZXY), then 3 per joint in file order
_JOINTS = ["Spine", "Neck", "LeftArm", "LeftForeArm", "LeftHand", "RightArm", "RightForeArm", "RightHand",
           "LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot"]


def write_bvh(path: pathlib.Path, n_frames: int = 4) -> None:
    """A y-up human (performer's left = +x, facing +z) whose left arm rises from hanging to horizontal
    and whose hips move 0.1 to the left per frame."""
    body = _chain(["Spine", "Neck"], [(0, 0.1, 0), (0, 0.5, 0)], (0, 0.2, 0))
    arms = [_chain(["LeftArm", "LeftForeArm", "LeftHand"], [(0.2, 0.45, 0), (0, -0.3, 0), (0, -0.25, 0)],
                   (0, -0.1, 0)),
            _chain(["RightArm", "RightForeArm", "RightHand"], [(-0.2, 0.45, 0), (0, -0.3, 0), (0, -0.25, 0)],
                   (0, -0.1, 0))]
    legs = [_chain(["LeftUpLeg", "LeftLeg", "LeftFoot"], [(0.1, 0, 0), (0, -0.45, 0), (0, -0.45, 0)], (0, 0, 0.1)),
            _chain(["RightUpLeg", "RightLeg", "RightFoot"], [(-0.1, 0, 0), (0, -0.45, 0), (0, -0.45, 0)],
                   (0, 0, 0.1))]
    spine = body(1)
    # the arms hang from the spine: insert them before the spine's closing brace
    spine = spine[:-1] + arms[0](2) + arms[1](2) + spine[-1:]
    lines = ["HIERARCHY", "ROOT Hips", "{", "  OFFSET 0 0 0",
             "  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"]
    lines += spine + legs[0](1) + legs[1](1) + ["}", "MOTION", f"Frames: {n_frames}", "Frame Time: 0.0333333"]
    for f in range(n_frames):
        values = [0.1 * f, 0.95, 0.0, 0, 0, 0]
        for name in _JOINTS:
            values += [90.0 * f / max(1, n_frames - 1), 0, 0] if name == "LeftArm" else [0, 0, 0]
        lines.append(" ".join(f"{v:g}" for v in values))
    path.write_text("\n".join(lines) + "\n")


def write_character(folder: pathlib.Path) -> dict:
    from torchretarget.synthetic.cartoon import synthetic_character

    ch = synthetic_character()
    folder.mkdir(parents=True)
    rgba = (ch.image.permute(1, 2, 0).clamp(0, 1).numpy() * 255).round().astype(np.uint8)
    iio.imwrite(folder / "texture.png", rgba)
    iio.imwrite(folder / "mask.png", (ch.mask.numpy() * 255).astype(np.uint8))
    joints = {_RENAME[n]: [float(x), float(y)] for n, (x, y) in ch.joints.items()}
    skeleton = [{"name": n, "loc": joints[n], "parent": _PARENT[n]} for n in _PARENT]
    (folder / "char_cfg.yaml").write_text(yaml.safe_dump({"width": rgba.shape[1], "height": rgba.shape[0],
                                                           "skeleton": skeleton}))
    return joints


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
