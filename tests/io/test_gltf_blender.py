"""scripts/check_blender.py: Blender 4.5 (bpy) imports a run's retargeted.glb, plays the written
action and lands on recovered.npz. Runs when a Python with bpy is found ($TORCHRETARGET_BPY_PYTHON,
.ci/bpy/bin/python as .ci/run makes it, or this interpreter)."""
import json
import os
import pathlib
import subprocess
import sys

import pytest

from torchretarget.cli import main

ROOT = pathlib.Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "check_blender.py"


def _bpy_python() -> str:
    candidates = [os.environ.get("TORCHRETARGET_BPY_PYTHON"), str(ROOT / ".ci" / "bpy" / "bin" / "python"),
                  sys.executable]
    for exe in filter(None, candidates):
        if pathlib.Path(exe).is_file() and subprocess.run([exe, "-c", "import bpy"], capture_output=True,
                                                          timeout=120).returncode == 0:
            return exe
    pytest.skip("no Python with bpy (pip install \"bpy==4.5.*\" in .ci/bpy, as .ci/run does)")


def _check(exe, run, *extra):
    return subprocess.run([exe, str(SCRIPT), str(run), *map(str, extra)], capture_output=True, text=True,
                          timeout=600)


def test_blender_plays_the_recovered_action(shared_data, tmp_path):
    exe = _bpy_python()
    run = tmp_path / "cesium"
    # CesiumMan's walk translates and scales joints: the written translation and scale channels count
    assert main(["run", str(ROOT / "configs" / "rig_recovery_cesiumman.yaml"), "--out", str(run),
                 "--set", "desired.stop=5", "--set", "run.progress=false"]) == 0
    out = _check(exe, run, "--json", tmp_path / "blender.json")
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    report = json.loads((tmp_path / "blender.json").read_text())
    assert report["frames"] == 5 and report["action"] == "recovered"
    assert report["worst_relative"] < 1e-4


def test_bad_run_folder_exits_2(tmp_path):
    exe = _bpy_python()
    out = _check(exe, tmp_path / "missing")
    assert out.returncode == 2
    assert out.stderr.strip().splitlines()[-1].startswith("error: ") and "retargeted.glb" in out.stderr
