"""The Khronos glTF validator (npm gltf-validator, in Node) on the GLB files that rig_recovery,
refine and rig_retarget runs write: no errors; warnings only those the input file already has."""
import collections
import pathlib

import pytest

from node_tools import run_js
from torchretarget.cli import main

CONFIGS = pathlib.Path(__file__).resolve().parents[2] / "configs"
# warnings of the input files themselves, which a copy of their nodes keeps: a skinned mesh that is
# not a root node (all five files), and one whose node has a transform (RobotExpressive's hands)
INPUT_WARNINGS = {"NODE_SKINNED_MESH_NON_ROOT", "NODE_SKINNED_MESH_LOCAL_TRANSFORMS"}


def _report(path):
    return run_js("validate.mjs", path, package="gltf-validator")[str(path)]


def _issues(report, severity):
    return collections.Counter(i["code"] for i in report["issues"] if i["severity"] == severity)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    if not (CONFIGS.parent.parent / "shared" / "data" / "rigged").is_dir():
        pytest.skip("real data folder ../shared/data/rigged is absent")
    root = tmp_path_factory.mktemp("validated")
    quiet = ["--set", "run.progress=false"]
    # RobotExpressive: weights that do not sum to one in the file, a morph target, rigid parts
    rec = root / "robot"
    assert main(["run", str(CONFIGS / "rig_recovery_cesiumman.yaml"), "--out", str(rec), *quiet,
                 "--set", "model.path=../../shared/data/rigged/RobotExpressive.glb",
                 "--set", "desired.animation=Wave", "--set", "desired.stop=3"]) == 0
    assert main(["refine", str(rec), "--key", "1:Head.rx=0.3", "--no-progress"]) == 0
    ret = root / "retarget"
    assert main(["run", str(CONFIGS / "rig_retarget_robot_to_female.yaml"), "--out", str(ret), *quiet,
                 "--set", "source.stop=2", "--set", "first_frame.solve=false", "--set", "output.gif_size=40",
                 "--set", "output.max_curves=4"]) == 0
    return {"rig_recovery": rec, "refine": root / "robot-refined-1", "rig_retarget": ret}


@pytest.mark.parametrize("kind", ["rig_recovery", "refine", "rig_retarget"])
def test_written_glb_has_no_validator_errors(runs, kind):
    report = _report(runs[kind] / "retargeted.glb")
    assert report["errors"] == 0, _issues(report, 0)
    assert set(_issues(report, 1)) <= INPUT_WARNINGS, _issues(report, 1)


def test_the_validator_sees_errors(shared_data):
    # the check can fail: RobotExpressive as shipped has unnormalised weights, 752 errors
    report = _report(shared_data / "rigged" / "RobotExpressive.glb")
    assert report["errors"] > 0 and "ACCESSOR_WEIGHTS_NON_NORMALIZED" in _issues(report, 0)
