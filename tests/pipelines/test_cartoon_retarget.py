"""The retarget stage end to end: synthetic pair, a real AnimatedDrawings target, and bad input."""
import math

import numpy as np
import pytest
import torch

from torchretarget.config.cartoon_target import TargetSection
from torchretarget.config.schema import from_dict
from torchretarget.core.errors import ConfigError, InputError, OutputError
from torchretarget.pipelines.cartoon_retarget import retarget_capture
from torchretarget.track.result import CaptureResult
from conftest import shared_file


def _capture(keypoints, names, masks=None):
    F, K = keypoints.shape[:2]
    masks = masks if masks is not None else torch.zeros(F, 8, 8, dtype=torch.bool)
    return CaptureResult(keypoints, torch.ones(F, K), list(names), [f"frame_{i:04d}" for i in range(F)],
                         torch.zeros(F, 10, 2), masks, torch.zeros(F - 1, 10, dtype=torch.long), torch.zeros(F - 1), [])


def _target(**kw):
    kw.setdefault("render", {"mp4": False, "supersample": 1})
    return from_dict(TargetSection, kw, "target")


@pytest.fixture(scope="module")
def synthetic_run(tmp_path_factory):
    from torchretarget.synthetic.cartoon import synthetic_cartoon
    clip = synthetic_cartoon(n_frames=8, width=128, height=128, motion="walk")
    cap = _capture(clip.joints.to(torch.float64), clip.joint_names, clip.masks)
    out = tmp_path_factory.mktemp("retarget")
    target = _target(render={"mp4": True, "supersample": 2})
    metrics = retarget_capture(target, cap, clip.images, out, fps=12, progress=False)
    return out, metrics, cap


@pytest.mark.slow
def test_synthetic_outputs(synthetic_run):
    out, metrics, cap = synthetic_run
    for name in ("retarget.npz", "animation.gif", "animation.mp4", "side_by_side.gif", "debug_overlay.gif",
                 "baseline.gif"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert len(list((out / "frames").glob("frame_*.png"))) == 8
    assert not list(out.glob(".*tmp*"))  # nothing half written left behind
    npz = np.load(out / "retarget.npz")
    F, K = cap.keypoints.shape[:2]
    V = npz["rest_vertices"].shape[0]
    assert npz["vertices"].shape == (F, V, 2) and npz["faces"].shape[1] == 3
    assert npz["handle_positions"].shape == (F, K, 2) and npz["handle_vertices"].shape == (K,)
    # handles hit their targets; the documented meaning of handle_vertices holds
    hit = npz["vertices"][:, npz["handle_vertices"]]
    assert np.abs(hit - npz["handle_positions"]).max() < 1e-6
    # frame 0 is the rest pose (no user pose given)
    assert np.abs(npz["vertices"][0] - npz["rest_vertices"]).max() < 1e-6
    assert metrics["arap"]["flipped_triangles_max"] == 0
    assert metrics["arap"]["handle_residual_max"] < 1e-6
    assert metrics["arap"]["arap_energy_mean"] < metrics["baseline"]["arap_energy_mean"]


def test_default_motion_keeps_bones_and_turns_them_like_the_source(synthetic_run):
    from torchretarget.pipelines.cartoon_retarget import SYNTHETIC_PARENTS
    out, metrics, cap = synthetic_run
    npz = np.load(out / "retarget.npz")
    src = cap.keypoints.numpy()
    names = list(npz["keypoint_names"])
    hp = npz["handle_positions"]
    assert metrics["motion"]["mapping"] == "skeleton"
    # the root follows the scaled displacement of the source root
    r = names.index("pelvis")
    assert np.allclose(hp[:, r] - hp[:1, r], metrics["motion_scale"] * (src[:, r] - src[:1, r]), atol=1e-6)
    for child, parent in SYNTHETIC_PARENTS.items():
        if parent is None:
            continue
        i, p = names.index(child), names.index(parent)
        tb, sb = hp[:, i] - hp[:, p], src[:, i] - src[:, p]
        # bone lengths kept exactly, and each bone turned by its source bone's angle since frame 0
        assert np.allclose(np.linalg.norm(tb, axis=1), np.linalg.norm(tb[0]), rtol=1e-9)
        turn = lambda b: np.angle((b[:, 0] + 1j * b[:, 1]) / (b[0, 0] + 1j * b[0, 1]))
        assert np.allclose(turn(tb), turn(sb), atol=1e-9)
    assert metrics["motion"]["bone_length_ratio_min"] == pytest.approx(1.0, abs=1e-9)
    assert metrics["motion"]["bone_length_ratio_max"] == pytest.approx(1.0, abs=1e-9)
    assert metrics["motion"]["bone_angle_error_deg_max"] < 1e-6
    # the scale is the ratio of the key-point sets' bounding-box diagonals
    tgt = hp[0]
    ratio = np.linalg.norm(np.ptp(tgt, 0)) / np.linalg.norm(np.ptp(src[0], 0))
    assert metrics["motion_scale"] == pytest.approx(ratio, rel=1e-9)
    # the refinement's energy never rises, and the sprite sheet's table matches its image
    e = metrics["refinement"]["energy_per_iteration"]
    assert len(e) == metrics["refinement"]["iterations"] + 1 and all(b <= a * (1 + 1e-12) for a, b in zip(e, e[1:]))
    import json
    import imageio.v3 as iio
    table = json.loads((out / "spritesheet.json").read_text())
    sheet = iio.imread(out / "spritesheet.png")
    assert len(table["frames"]) == 8 and sheet.shape[2] == 4
    assert sheet.shape[:2] == (table["meta"]["size"]["h"], table["meta"]["size"]["w"])
    frame3 = iio.imread(out / "frames" / "frame_0003.png")
    f3 = table["frames"][3]["frame"]
    cell = sheet[f3["y"]:f3["y"] + f3["h"], f3["x"]:f3["x"] + f3["w"]].astype(float)
    a = cell[..., 3:] / 255.0  # the sheet is transparent; over white it is the rendered frame
    assert np.abs(cell[..., :3] * a + 255.0 * (1 - a) - frame3[..., :3]).max() <= 2.0


def test_first_frame_pose_and_rigidity(tmp_path):
    from torchretarget.synthetic.cartoon import synthetic_character
    ch = synthetic_character()
    names = list(ch.joints)
    kp = torch.tensor([ch.joints[n] for n in names], dtype=torch.float64)
    F = 4
    motion = kp[None].repeat(F, 1, 1)
    motion[:, names.index("l_hand"), 0] += torch.arange(F) * 2.0
    hand = kp[names.index("l_hand")]
    pose = {"l_hand": [float(hand[0]) + 6.0, float(hand[1]) - 8.0]}
    target = _target(keypoints={n: list(ch.joints[n]) for n in names}, pose=pose,
                     arap={"rigidity": {"pelvis": 20.0}}, baseline=False, motion={"mapping": "displacement"},
                     render={"mp4": False, "supersample": 1, "side_by_side": False, "debug_overlay": False,
                             "png_frames": False})
    m = retarget_capture(target, _capture(motion, names), torch.rand(F, 4, 32, 32), tmp_path, progress=False)
    npz = np.load(tmp_path / "retarget.npz")
    k = names.index("l_hand")
    assert np.allclose(npz["handle_positions"][0, k], pose["l_hand"])
    assert np.allclose(npz["handle_positions"][:, k, 0] - pose["l_hand"][0], m["motion_scale"] * np.arange(F) * 2.0)
    # displacement mapping: every handle is its pose plus the scaled source displacement
    start = kp.numpy().copy()
    start[k] = pose["l_hand"]
    src = motion.numpy()
    assert np.allclose(npz["handle_positions"], start[None] + m["motion_scale"] * (src - src[:1]), atol=1e-9)
    assert m["motion"]["mapping"] == "displacement" and m["motion"]["bone_length_ratio_max"] > 1.0
    assert np.abs(npz["vertices"][:, npz["handle_vertices"]] - npz["handle_positions"]).max() < 1e-6
    assert npz["triangle_weights"].max() == 20.0 and npz["triangle_weights"].min() == 1.0
    assert "baseline" not in m and not (tmp_path / "baseline.gif").exists()


def test_bad_input(tmp_path):
    from torchretarget.synthetic.cartoon import synthetic_character
    ch = synthetic_character()
    names = list(ch.joints)
    kp = torch.tensor([ch.joints[n] for n in names], dtype=torch.float64)[None].repeat(3, 1, 1)
    imgs = torch.rand(3, 4, 16, 16)
    # names that differ between source and target
    with pytest.raises(InputError, match=r"missing on the target: \['head'\]"):
        retarget_capture(_target(keypoints={n: list(ch.joints[n]) for n in names if n != "head"}),
                         _capture(kp, names), imgs, tmp_path / "a", progress=False)
    wrong = names[:-1] + ["tail"]
    with pytest.raises(InputError, match="tail"):
        retarget_capture(_target(), _capture(kp, wrong), imgs, tmp_path / "b", progress=False)
    # a key-point outside the target shape
    outside = {n: list(ch.joints[n]) for n in names}
    outside["head"] = [1.0, 1.0]
    with pytest.raises(InputError, match="target.keypoints.head"):
        retarget_capture(_target(keypoints=outside), _capture(kp, names), imgs, tmp_path / "c", progress=False)
    # a target without a silhouette
    import imageio.v3 as iio
    blank = tmp_path / "blank.png"
    iio.imwrite(blank, np.zeros((40, 40, 4), dtype=np.uint8))
    with pytest.raises(InputError, match="no silhouette"):
        retarget_capture(_target(image=str(blank), keypoints={n: [5.0, 5.0] for n in names}),
                         _capture(kp, names), imgs, tmp_path / "d", progress=False)
    # a degenerate mesh: a tolerance that leaves fewer than three outline points
    with pytest.raises(InputError, match="at least 3"):
        retarget_capture(_target(mesh={"tolerance": 1000.0}), _capture(kp, names), imgs, tmp_path / "e",
                         progress=False)
    # an unwritable output folder: nothing is written
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OutputError):
        retarget_capture(_target(), _capture(kp, names), imgs, blocker / "out", progress=False)
    # config-level checks
    with pytest.raises(ConfigError, match="target.pose"):
        from_dict(TargetSection, {"keypoints": {"a": [1, 2]}, "pose": {"b": [1, 2]}}, "target")
    with pytest.raises(ConfigError, match="target.keypoints"):
        from_dict(TargetSection, {"image": str(blank)}, "target")


@pytest.mark.slow
def test_animated_drawings_target(shared_data, tmp_path):
    from torchretarget.io.characters import read_animated_drawing
    folder = shared_file("characters", "animated-drawings", "char4")
    joints = read_animated_drawing(folder).joints
    names = list(joints)
    kp = torch.tensor([joints[n] for n in names], dtype=torch.float64)
    # a waving motion: the left arm swings about the shoulder (a source twice the target's size)
    F = 6
    frames = []
    for th in torch.linspace(0, 0.5, F).tolist():
        q = kp.clone()
        sh = q[names.index("left_shoulder")]
        R = torch.tensor([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]], dtype=torch.float64)
        for n in ("left_elbow", "left_hand"):
            q[names.index(n)] = (q[names.index(n)] - sh) @ R.T + sh
        frames.append(q * 2.0)
    target = _target(character=str(folder), arap={"rigidity": {"torso": 10.0}})  # picture, mask, joints
    m = retarget_capture(target, _capture(torch.stack(frames), names), torch.rand(F, 4, 64, 48), tmp_path,
                         progress=False)
    assert m["motion_scale"] == pytest.approx(0.5)
    assert m["arap"]["flipped_triangles_max"] == 0
    assert m["arap"]["handle_residual_max"] < 1e-6
    assert m["arap"]["arap_energy_mean"] < m["baseline"]["arap_energy_mean"]
    assert 1000 <= m["n_vertices"] <= 2500


def _character_folder(folder, joints=None):
    """The synthetic character written as an AnimatedDrawings folder."""
    import imageio.v3 as iio
    import yaml
    from torchretarget.synthetic.cartoon import synthetic_character
    ch = synthetic_character()
    folder.mkdir()
    rgba = (ch.image.permute(1, 2, 0).clamp(0, 1) * 255).round().to(torch.uint8).numpy()
    iio.imwrite(folder / "texture.png", rgba)
    iio.imwrite(folder / "mask.png", ch.mask.to(torch.uint8).numpy() * 255)
    joints = joints if joints is not None else [{"name": n, "loc": [float(x), float(y)], "parent": None}
                                                for n, (x, y) in ch.joints.items()]
    (folder / "char_cfg.yaml").write_text(yaml.safe_dump({"skeleton": joints}))
    return ch


def test_character_folder_target_picks_the_sources_joints(tmp_path):
    ch = _character_folder(tmp_path / "char")
    names = [n for n in ch.joints if n != "head"]  # the source marks fewer joints than the drawing has
    kp = torch.tensor([ch.joints[n] for n in names], dtype=torch.float64)[None].repeat(3, 1, 1)
    moved = dict(ch.joints)
    moved["l_hand"] = (moved["l_hand"][0] + 1.0, moved["l_hand"][1])  # a keypoints entry overrides the file
    target = _target(character=str(tmp_path / "char"), keypoints={"l_hand": list(moved["l_hand"])}, baseline=False,
                     render={"mp4": False, "supersample": 1, "side_by_side": False, "debug_overlay": False})
    retarget_capture(target, _capture(kp, names), torch.rand(3, 4, 16, 16), tmp_path / "out", progress=False)
    npz = np.load(tmp_path / "out" / "retarget.npz")
    assert list(npz["keypoint_names"]) == names
    rest = npz["rest_vertices"][npz["handle_vertices"]]
    want = np.array([moved[n] for n in names])
    assert np.abs(rest - want).max() < 1e-3  # the handles sit on the joints (and the override)
    # a source key-point the drawing lacks is named
    with pytest.raises(InputError, match=r"missing on the target: \['tail'\]"):
        retarget_capture(_target(character=str(tmp_path / "char")), _capture(kp, names[:-1] + ["tail"]),
                         torch.rand(3, 4, 16, 16), tmp_path / "out2", progress=False)


@pytest.mark.parametrize("joints, fragment", [
    ([{"name": "a"}], "skeleton[0]: expected {name, loc: [x, y]}"),
    ([{"name": "a", "loc": [1, "x"]}], "skeleton[0]"),
    ("nothing", "skeleton: expected a list of joints"),
])
def test_bad_character_folder_is_named(tmp_path, joints, fragment):
    from torchretarget.io.characters import read_animated_drawing
    _character_folder(tmp_path / "char", joints=joints)
    with pytest.raises(InputError, match="char_cfg.yaml") as info:
        read_animated_drawing(tmp_path / "char")
    assert fragment in str(info.value)
    (tmp_path / "char" / "mask.png").unlink()
    with pytest.raises(InputError, match=r"mask.png: missing"):
        read_animated_drawing(tmp_path / "char")
    with pytest.raises(InputError, match="no such character folder"):
        read_animated_drawing(tmp_path / "elsewhere")


def test_inverted_triangles_are_counted_and_named(tmp_path, caplog):
    """A hand dragged through the body folds the mesh: with the guard off, metrics.json counts the inverted
    triangles per frame and the warning names the frames; with the guard on they are gone."""
    import logging
    from torchretarget.synthetic.cartoon import synthetic_character
    ch = synthetic_character()
    names = list(ch.joints)
    kp = torch.tensor([ch.joints[n] for n in names], dtype=torch.float64)
    F = 4
    motion = kp[None].repeat(F, 1, 1)
    k, other = names.index("l_hand"), names.index("r_hand")
    motion[:, k] += (kp[other] - kp[k])[None] * torch.linspace(0, 0.9, F, dtype=torch.float64)[:, None]
    render = {"mp4": False, "supersample": 1, "side_by_side": False, "debug_overlay": False, "png_frames": False,
              "spritesheet": False}
    metrics = {}
    for rounds in (0, 12):
        target = _target(keypoints={n: list(ch.joints[n]) for n in names}, baseline=False,
                         motion={"mapping": "displacement"}, arap={"flip_rounds": rounds}, render=render)
        with caplog.at_level(logging.WARNING):
            caplog.clear()
            metrics[rounds] = retarget_capture(target, _capture(motion, names), torch.rand(F, 4, 32, 32),
                                               tmp_path / str(rounds), progress=False,
                                               log=logging.getLogger("test.retarget"))
        warned = [r.getMessage() for r in caplog.records if "inverted triangles remain" in r.getMessage()]
        ref = metrics[rounds]["refinement"]
        if rounds == 0:
            bad = [f for f, n in enumerate(metrics[0]["arap"]["flipped_triangles"]) if n > 0]
            assert bad and ref["flip_guard_unresolved_frames"] == bad and str(bad) in warned[0]
    assert metrics[12]["arap"]["flipped_triangles_max"] == 0  # (0, 1, 5, 9 per frame without the guard)
    assert metrics[12]["refinement"]["flip_guard_frames"] == metrics[0]["refinement"]["flip_guard_frames"]
