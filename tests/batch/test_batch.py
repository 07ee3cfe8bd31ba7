"""`torchretarget batch`: isolation, resume and the summary, on a local Ray (2 CPUs) and sequentially.

The shots are the built-in synthetic rig recovery on 2-3 frames (well under a second each once the worker
has imported torch); one config of the three is broken.
"""
import json
import pathlib
import sys

import numpy as np
import pytest
import yaml

from torchretarget.cli import main

SMALL = """task: rig_recovery
name: {name}
desired:
  animation: Bend
  stop: {stop}
output:
  glb: false
  curves: false
"""


def _write_configs(folder: pathlib.Path) -> pathlib.Path:
    folder.mkdir()
    (folder / "a.yaml").write_text(SMALL.format(name="a", stop=3))
    (folder / "b.yaml").write_text(SMALL.format(name="b", stop=2))
    (folder / "c.yaml").write_text("task: rig_recovery\nrecovery:\n  nonsense: 1\n")  # does not load
    return folder


@pytest.fixture(scope="module")
def local_ray():
    """A local Ray with 2 CPUs for this module (its start is paid once); batch uses it and leaves it running."""
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install -e '.[batch]')")
    from torchretarget.batch.runner import ray_init

    ray_init(None, 2)  # the batch's own local start: 2 CPUs, workers importing this checkout, at nice 0
    yield ray
    ray.shutdown()


def _batch(capsys, *args) -> tuple:
    code = main(["batch", *map(str, args), "--no-progress"])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _check_first_and_second_run(capsys, tmp_path, *backend):
    configs = _write_configs(tmp_path / "configs")
    out = tmp_path / "batch"
    code, stdout, stderr = _batch(capsys, configs / "*.yaml", "--out", out, *backend)
    assert code == 2
    errors = [line for line in stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and errors[0].startswith("error: c: ") and "recovery.nonsense: unknown key" in errors[0]
    assert "1 of 3 shots failed" in stderr
    summary = json.loads((out / "batch.json").read_text())
    assert [(s["shot"], s["status"]) for s in summary["shots"]] == [("a", "finished"), ("b", "finished"),
                                                                  ("c", "failed")]
    assert summary["counts"] == {"finished": 2, "failed": 1}
    for name, frames in (("a", 3), ("b", 2)):
        run = json.loads((out / name / "run.json").read_text())
        assert run["task"] == "rig_recovery" and run["summary"]["frames"] == frames
    shot_a = summary["shots"][0]
    assert shot_a["run_folder"] == "a" and shot_a["task"] == "rig_recovery" and shot_a["seconds"] > 0
    assert set(shot_a["metrics"]) >= {"vertex_error.max_relative"}
    assert summary["shots"][2]["error"] == errors[0][len("error: c: "):]
    index = (out / "index.html").read_text()
    assert 'href="a/report.html"' in index and 'href="b/report.html"' in index
    stamp = (out / "a" / "run.json").stat().st_mtime_ns

    # again: the two finished shots are skipped (untouched), the broken one fails again
    code, stdout, stderr = _batch(capsys, configs / "*.yaml", "--out", out, *backend)
    assert code == 2 and "1 of 3 shots failed" in stderr
    assert "skipped a:" in stdout and "skipped b:" in stdout
    summary = json.loads((out / "batch.json").read_text())
    assert [s["status"] for s in summary["shots"]] == ["skipped", "skipped", "failed"]
    assert summary["shots"][0]["metrics"] == shot_a["metrics"]
    assert (out / "a" / "run.json").stat().st_mtime_ns == stamp
    return configs, out


def test_sequential_backend_isolates_failures_and_resumes(capsys, tmp_path):
    configs, out = _check_first_and_second_run(capsys, tmp_path, "--no-ray")
    assert json.loads((out / "batch.json").read_text())["backend"] == "sequential"

    # a finished folder made from another resolved config is never overwritten: that shot fails
    (configs / "a.yaml").write_text(SMALL.format(name="a", stop=2))
    before = (out / "a" / "config.yaml").read_text()
    code, _, stderr = _batch(capsys, configs / "a.yaml", "--out", out, "--no-ray")
    assert code == 2 and "another resolved config" in stderr and "desired.stop" in stderr
    assert (out / "a" / "config.yaml").read_text() == before

    # a folder there that is not a finished run (no run.json) is not taken as done, nor overwritten
    (out / "b" / "run.json").unlink()
    code, _, stderr = _batch(capsys, configs / "b.yaml", "--out", out, "--no-ray")
    assert code == 2 and "is not a finished run folder" in stderr


def test_ray_backend_isolates_failures_and_resumes(capsys, tmp_path, local_ray):
    _, out = _check_first_and_second_run(capsys, tmp_path)
    summary = json.loads((out / "batch.json").read_text())
    assert summary["backend"] == "ray" and summary["threads"] == 1


def test_ray_shot_equals_torchretarget_run_bit_for_bit(capsys, tmp_path, local_ray):
    configs = _write_configs(tmp_path / "configs")
    assert main(["run", str(configs / "a.yaml"), "--out", str(tmp_path / "plain"), "--no-progress"]) == 0
    code, _, _ = _batch(capsys, configs / "a.yaml", "--out", tmp_path / "batch")
    assert code == 0
    plain, shot = tmp_path / "plain", tmp_path / "batch" / "a"
    assert json.loads((tmp_path / "batch" / "batch.json").read_text())["backend"] == "ray"
    assert (plain / "config.yaml").read_text() == (shot / "config.yaml").read_text()
    with np.load(plain / "recovered.npz") as p, np.load(shot / "recovered.npz") as s:
        assert sorted(p.files) == sorted(s.files)
        for key in p.files:
            assert p[key].dtype == s[key].dtype and p[key].tobytes() == s[key].tobytes(), key
    assert (plain / "rig_params.json").read_bytes() == (shot / "rig_params.json").read_bytes()

    def untimed(path):
        data = json.loads(path.read_text())
        return {k: v for k, v in data.items() if "second" not in k and "time" not in k and k != "frames_per_second"}
    assert untimed(plain / "metrics.json") == untimed(shot / "metrics.json")


def test_without_ray_the_shots_run_in_process_and_it_says_so(capsys, tmp_path, monkeypatch):
    configs = _write_configs(tmp_path / "configs")
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    code, stdout, _ = _batch(capsys, configs / "b.yaml", "--out", tmp_path / "out")
    assert code == 0
    assert "Ray is not installed (pip install 'torchretarget[batch]'): running 1 shot(s) one after another" in stdout
    assert json.loads((tmp_path / "out" / "batch.json").read_text())["backend"] == "sequential"


@pytest.mark.parametrize("args, message", [
    (["nothing/*.yaml"], "no config file matches"),
    (["CFG", "--grid", "recovery.wu"], "--grid 'recovery.wu': expected KEY=V1,V2"),
    (["CFG", "--grid", "recovery.wu="], "no values"),
    (["CFG", "--workers", "0"], "--workers: expected a positive integer, got '0'"),
    (["CFG", "--threads", "two"], "--threads: expected a positive integer"),
    (["CFG", "--ray", "auto", "--no-ray"], "--ray auto: expected Ray to be used"),
])
def test_bad_arguments_exit_2_with_one_error_line(capsys, tmp_path, args, message):
    configs = _write_configs(tmp_path / "configs")
    args = [str(configs / "b.yaml") if a == "CFG" else a for a in args]
    code, stdout, stderr = _batch(capsys, *args, "--out", tmp_path / "out", "--no-ray")
    assert code == 2
    assert stderr.strip().count("\n") == 0 and stderr.startswith("error: ") and message in stderr, stderr
    assert not (tmp_path / "out").exists()


def test_grid_shots_get_their_values_and_names(capsys, tmp_path):
    configs = _write_configs(tmp_path / "configs")
    code, _, _ = _batch(capsys, configs / "b.yaml", "--grid", "recovery.wu=100,5000", "--out", tmp_path / "out",
                        "--no-ray")
    assert code == 0
    summary = json.loads((tmp_path / "out" / "batch.json").read_text())
    assert [(s["shot"], s["grid"]) for s in summary["shots"]] == [
        ("b-recovery.wu=100", {"recovery.wu": 100}), ("b-recovery.wu=5000", {"recovery.wu": 5000})]
    resolved = yaml.safe_load((tmp_path / "out" / "b-recovery.wu=100" / "config.yaml").read_text())
    assert resolved["recovery"]["wu"] == 100.0 and resolved["run"]["progress"] is False


@pytest.mark.parametrize("backend", ["sequential", "ray"])
def test_a_shot_failing_while_it_runs_leaves_no_folder(capsys, tmp_path, backend, request):
    if backend == "ray":
        request.getfixturevalue("local_ray")
    configs = _write_configs(tmp_path / "configs")
    (configs / "model.glb").write_text("not a glTF file")  # exists (passes the input check), fails to read
    (configs / "bad_model.yaml").write_text("task: rig_recovery\nmodel:\n  path: model.glb\n")
    out = tmp_path / "out"
    code, _, stderr = _batch(capsys, configs / "b.yaml", configs / "bad_model.yaml", "--out", out,
                             *(["--no-ray"] if backend == "sequential" else []))
    assert code == 2 and "1 of 2 shots failed" in stderr
    summary = json.loads((out / "batch.json").read_text())
    assert [s["status"] for s in summary["shots"]] == ["finished", "failed"]
    error = summary["shots"][1]["error"]
    assert "model.glb" in error and f"error: bad_model: {error}" in stderr
    assert sorted(p.name for p in out.iterdir()) == ["b", "batch.json", "index.html"]


def test_any_exception_of_a_shot_is_its_failure_with_its_type(tmp_path, monkeypatch):
    import torchretarget.pipelines as pipelines
    from torchretarget.batch.runner import run_shot

    def boom(cfg, out):
        raise RuntimeError("disk on fire")
    monkeypatch.setattr(pipelines, "execute", boom)
    outcome = run_shot(None, str(tmp_path / "x"), None)
    assert outcome["status"] == "failed" and outcome["error"] == "RuntimeError: disk on fire"
