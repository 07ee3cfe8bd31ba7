"""scripts/eval_capture.py's argument handling (no clip is rendered or tracked here): ``--calibrate`` fits one map
per ``--harness`` given, each on that harness's clips; the fit itself on a closed-form case."""
import importlib.util
import pathlib

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture
def script(monkeypatch):
    # the script sets these with setdefault when it loads: set here, they are restored after the test
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "1")
    monkeypatch.setenv("OMP_WAIT_POLICY", "PASSIVE")
    spec = importlib.util.spec_from_file_location("eval_capture", ROOT / "scripts" / "eval_capture.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture
def fake_clips(script, monkeypatch):
    """run_case replaced by a stub whose calibration pairs name the clip's harness (scores 1 on region's
    clips, 2 on point's); the calls and the fits it leads to are recorded."""
    calls, fits = [], []

    def run_case(folder, motion, style, n_frames, max_size, plain=None, true_masks=False, skeleton=True,
                 harness="region", plain_cache=None):
        calls.append((pathlib.Path(folder).name, harness))
        score = np.full(4, 1.0 if harness == "region" else 2.0)
        return {"clip": None, "ours": (0.5, 1.0, 0.5, None), "plain": (0.6, 1.2, 0.6, None), "ours_s": 0.0,
                "plain_s": 0.0, "calibration": (score, 0.1 * score)}

    monkeypatch.setattr(script, "run_case", run_case)
    monkeypatch.setattr(script, "load_plain", lambda: None)
    monkeypatch.setattr(script, "report_calibration",
                        lambda pairs, harness: fits.append((harness, [p[0] for p in pairs],
                                                            sorted({float(s) for p in pairs for s in p[1]}))))
    return calls, fits


def test_calibrate_fits_each_harness_on_its_own_clips(script, fake_clips, tmp_path):
    calls, fits = fake_clips
    argv = ["--data", str(tmp_path), "--characters", "char1", "char2", "--harness", "point", "region", "point"]
    assert script.main(argv + ["--calibrate"]) == 0
    # each clip under each harness once (a harness named twice runs once), in the order given
    assert calls == [("char1", "point"), ("char1", "region"), ("char2", "point"), ("char2", "region")]
    assert fits == [("point", ["char1", "char2"], [2.0]), ("region", ["char1", "char2"], [1.0])]
    calls.clear()
    fits.clear()
    assert script.main(argv) == 0 and len(calls) == 4 and fits == []  # no --calibrate: no fit


def test_calibration_report_names_its_harness(script, capsys):
    """Errors exactly twice the scores over three characters: the isotonic fit is that line, at every knot."""
    rng = np.random.default_rng(0)
    pairs = []
    for name in ("char1", "char2", "char3"):
        score = rng.uniform(0.05, 3.0, 400)
        pairs.append((name, score, 2.0 * score))
    knots = script.fit_calibration(np.concatenate([p[1] for p in pairs]), np.concatenate([p[2] for p in pairs]))
    x, y = np.asarray(knots).T
    assert len(knots) >= 10 and np.all(np.diff(x) > 0) and np.allclose(y, 2.0 * x, atol=0.02)
    script.report_calibration(pairs, "point")
    out = capsys.readouterr().out
    assert "(3 clips, point harness)" in out and f"_CALIBRATION = {knots!r}  # point harness" in out
    assert "leave one character out: confidence vs error" in out
    script.report_calibration(pairs[:1], "region")  # one character: nothing to leave it out for, no row
    out = capsys.readouterr().out
    assert "(1 clips, region harness)" in out and "refitted: " in out and "leave one character out" not in out


def test_a_missing_data_folder_exits_2(script, tmp_path, capsys):
    assert script.main(["--data", str(tmp_path / "absent"), "--calibrate"]) == 2
    assert capsys.readouterr().err.startswith(f"error: {tmp_path / 'absent'}: no such folder")
