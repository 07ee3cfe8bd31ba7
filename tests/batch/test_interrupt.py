"""Ctrl-C in the batch's driver: the shots not done are cancelled, batch.json keeps what finished, status 130,
and no folder that looks finished is left by the interrupted shot (a real SIGINT to a subprocess)."""
import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
QUICK = ("task: rig_recovery\nname: {name}\ndesired:\n  animation: Bend\n  stop: 2\noutput:\n  glb: false\n"
         "  curves: false\n")
# about 90 s alone on this machine: it is still running when the signal comes
SLOW = ("task: rig_recovery\nname: slow\ndesired:\n  animation: Bend\n  fps: 240\nrecovery:\n  tolerance: 0\n"
        "  max_iter: 200\noutput:\n  glb: false\n  curves: false\n")


def _interrupt_batch(tmp_path, *args) -> tuple:
    configs = tmp_path / "configs"
    configs.mkdir()
    (configs / "a.yaml").write_text(QUICK.format(name="a"))
    (configs / "b_slow.yaml").write_text(SLOW)
    (configs / "c.yaml").write_text(QUICK.format(name="c"))
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-m", "torchretarget", "batch", str(configs / "*.yaml"), "--out", str(out),
                             "--no-progress", *args], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        # wait until the quick shot a is recorded as finished (batch.json is rewritten after every shot)
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                statuses = [s["status"] for s in json.loads((out / "batch.json").read_text())["shots"]]
            except (OSError, ValueError, KeyError):
                statuses = []
            if statuses[:1] == ["finished"]:
                break
            time.sleep(0.2)
        else:
            pytest.fail(f"the batch did not finish its first shot in time: {proc.communicate(timeout=60)}")
        time.sleep(1.0)  # the slow shot is running now
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc.returncode, stdout, stderr, out


@pytest.mark.parametrize("backend", ["sequential", "ray"])
def test_ctrl_c_cancels_the_rest_and_keeps_what_finished(tmp_path, backend):
    if backend == "ray":
        pytest.importorskip("ray", reason="Ray is not installed (pip install -e '.[batch]')")
    code, stdout, stderr, out = _interrupt_batch(tmp_path, *(["--no-ray"] if backend == "sequential" else
                                                              ["--workers", "1"]))
    assert code == 130, (stdout, stderr)
    summary = json.loads((out / "batch.json").read_text())
    assert summary["interrupted"] is True and summary["backend"] == backend
    statuses = {s["shot"]: s["status"] for s in summary["shots"]}
    assert statuses == {"a": "finished", "b_slow": "cancelled", "c": "cancelled"}, statuses
    assert "interrupted: 2 shot(s) cancelled" in stderr
    # the interrupted shot left nothing: no b_slow folder, no partial folder
    assert sorted(p.name for p in out.iterdir()) == ["a", "batch.json", "index.html"]
    assert (out / "a" / "run.json").is_file()
