"""`torchretarget refine` on a cartoon run: corrected key-points propagate, the retargeting follows."""
import hashlib
import json

import numpy as np
import pytest
import yaml

from torchretarget.cli import main

CFG = {"task": "cartoon", "run": {"progress": False},
       "source": {"synthetic": {"n_frames": 10, "width": 128, "height": 128}},
       "target": {"render": {"mp4": False, "png_frames": False, "debug_overlay": False}, "baseline": False}}


def _hashes(folder):
    return {p.relative_to(folder): hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("cartoon_refine")
    cfg = root / "c.yaml"
    cfg.write_text(yaml.safe_dump(CFG))
    out = root / "run"
    assert main(["run", str(cfg), "--out", str(out)]) == 0
    return out


def test_correction_holds_propagates_and_retargets(run, tmp_path):
    before = _hashes(run)
    old_cap = json.loads((run / "capture.json").read_text())
    k = old_cap["keypoint_names"].index("l_hand")
    x, y = old_cap["keypoints"][4][k]
    new = tmp_path / "refined"
    assert main(["refine", str(run), "--key", f"4:l_hand={x + 6:.3f},{y - 4:.3f}", "--out", str(new),
                 "--no-progress"]) == 0
    assert _hashes(run) == before, "refining never changes the earlier run"
    cap = json.loads((new / "capture.json").read_text())
    kp, old = np.asarray(cap["keypoints"]), np.asarray(old_cap["keypoints"])
    assert np.allclose(kp[4, k], [x + 6, y - 4], atol=1e-3)  # the keyframe holds exactly
    assert np.allclose(kp[0], old[0])  # frame 0 is a keyframe, untouched
    moved = np.linalg.norm(kp[:, k] - old[:, k], axis=-1)
    assert np.all(np.diff(moved[:5]) > 0)  # ramps up to the corrected frame: no step
    others = [i for i in range(len(cap["keypoint_names"])) if i != k]
    assert np.allclose(kp[:, others], old[:, others])  # other key-points unchanged
    old_rt, new_rt = np.load(run / "retarget.npz"), np.load(new / "retarget.npz")
    assert not np.allclose(old_rt["handle_positions"][4], new_rt["handle_positions"][4])
    assert np.allclose(old_rt["handle_positions"][0], new_rt["handle_positions"][0])
    metrics = json.loads((new / "metrics.json").read_text())
    assert metrics["refinement"]["keyframes"] == [0, 4]
    assert (new / "side_by_side.gif").is_file()


@pytest.mark.parametrize("key, fragment", [("4:nose=1,2", "nose"), ("40:l_hand=1,2", "out of range"),
                                           ("4:l_hand=abc", "FRAME:KEYPOINT=X,Y"),
                                           ("6:l_hand=5,5", "silhouette"),
                                           ("2.5:l_hand=1,2", "frame '2.5' is not an integer frame index")])
def test_bad_corrections_exit_2_and_write_nothing(run, tmp_path, capsys, key, fragment):
    new = tmp_path / "refined"
    assert main(["refine", str(run), "--key", key, "--out", str(new), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and fragment in err and "Traceback" not in err
    assert not new.exists()


def test_keys_file_moves_key_points_like_key_flags(run, tmp_path):
    cap = json.loads((run / "capture.json").read_text())
    k = cap["keypoint_names"].index("l_hand")
    x, y = cap["keypoints"][4][k]
    (tmp_path / "fix.yaml").write_text(f"4: {{l_hand: [{x + 6:.3f}, {y - 4:.3f}]}}\n")
    assert main(["refine", str(run), "--keys", str(tmp_path / "fix.yaml"), "--out", str(tmp_path / "a"),
                 "--no-progress"]) == 0
    assert main(["refine", str(run), "--key", f"4:l_hand={x + 6:.3f},{y - 4:.3f}", "--out", str(tmp_path / "b"),
                 "--no-progress"]) == 0
    a = json.loads((tmp_path / "a" / "capture.json").read_text())["keypoints"]
    b = json.loads((tmp_path / "b" / "capture.json").read_text())["keypoints"]
    assert np.allclose(a, b, atol=1e-6)


def test_true_corrections_lower_the_mean_error(run, tmp_path):
    # issue 10: corrections with the true positions must not make the clip worse (carrying the last
    # correction forward whole did); here at the two worst (frame, key-point) pairs
    from torchretarget.synthetic.cartoon import synthetic_cartoon
    truth = synthetic_cartoon(n_frames=10, width=128, height=128).joints.numpy()
    cap = json.loads((run / "capture.json").read_text())
    kp, names = np.asarray(cap["keypoints"]), cap["keypoint_names"]
    err = np.linalg.norm(kp - truth, axis=-1)
    err[0] = 0
    worst = np.argsort(err, axis=None)[::-1]
    keys, frames = [], set()
    for i in worst:
        f, k = divmod(int(i), err.shape[1])
        if f in frames:
            continue
        frames.add(f)
        keys += ["--key", f"{f}:{names[k]}={truth[f, k, 0]:.3f},{truth[f, k, 1]:.3f}"]
        if len(frames) == 2:
            break
    new = tmp_path / "refined"
    assert main(["refine", str(run), *keys, "--out", str(new), "--no-progress"]) == 0
    before = json.loads((run / "metrics.json").read_text())["capture"]["ground_truth"]["mean_error_px"]
    after = json.loads((new / "metrics.json").read_text())["capture"]["ground_truth"]["mean_error_px"]
    assert after < before


def test_keys_file_errors_name_the_file_and_line(run, tmp_path, capsys):
    (tmp_path / "fix.yaml").write_text("4: {l_hand: [10, 20]}\n5: {nose: [1, 2]}\n")
    assert main(["refine", str(run), "--keys", str(tmp_path / "fix.yaml"), "--out", str(tmp_path / "a"),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {tmp_path / 'fix.yaml'}:2: key: the capture has no key-point named 'nose'")
    assert not (tmp_path / "a").exists()
