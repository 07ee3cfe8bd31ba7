"""Issue 13 on the real pair: the chooser's curves against the thesis's energy, foot skate, the GIF's rows."""
import json
import pathlib
import warnings

import numpy as np
import pytest
import torch

from torchretarget.core.errors import RetargetWarning
from torchretarget.config.rig_retarget import RetargetRecoveryOptions
from torchretarget.pipelines.rig_retarget import foot_skate, is_loop, joint_consistent_pairs, retarget_rig
from torchretarget.rig import load_rig

ROOT = pathlib.Path(__file__).resolve().parents[2]
DATA = ROOT.parent / "shared" / "data" / "rigged"


@pytest.fixture(scope="module")
def pair():
    if not (DATA / "RobotExpressive.glb").is_file() or not (DATA / "QuaterniusCasualFemale.glb").is_file():
        pytest.skip(f"real data folder {DATA} is absent")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RetargetWarning)
        return load_rig(DATA / "RobotExpressive.glb"), load_rig(DATA / "QuaterniusCasualFemale.glb")


@pytest.mark.slow
def test_auto_parameters_hold_what_the_source_does_not_move(pair):
    robot, female = pair
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RetargetWarning)
        res = retarget_rig(robot, female, animation="Walking", stop=6, solve_first_frame=True,
                           recovery=RetargetRecoveryOptions(parameters="auto", hold=None), progress=False)
    chosen = res.metrics["recovery"]["parameters"]
    spans = res.metrics["parameter_ranges"]["spans"]
    assert chosen["reasons"]["still"] > 10 and chosen["reasons"]["moving"] > 10
    # held exactly: the still ones keep their first-frame values (no compensating twist can appear)
    for name in chosen["held_names"]:
        assert spans[name][1] < 1e-6, name
    assert "Abdomen.rz" in chosen["held_names"] and "Torso.rz" in chosen["held_names"]  # source span 0.00
    # the root above feet and body is held too (its children redo any pose of it)
    assert {"Bone.ry", "Bone.tx"} <= set(chosen["held_redundant"])
    assert set(res.solved) == set(female.param_names) - set(chosen["held_names"]) - set(chosen["held_redundant"])
    skate = res.metrics["foot_skate"]
    assert skate["unit"].startswith("percent")


def test_foot_skate_closed_form(pair):
    robot, female = pair
    # a foot that stays planted on one side and slides by 1 % of its leg per frame on the other
    js, jt = robot.n_joints, female.n_joints
    f = 6
    s = torch.zeros(f, js, 3, dtype=torch.float64)
    t = torch.zeros(f, jt, 3, dtype=torch.float64)
    k = female.joint_names.index("Foot.L")
    from torchretarget.pipelines.rig_retarget import leg_length
    t[:, k, 0] = 0.01 * leg_length(female, "Foot.L") * torch.arange(f, dtype=torch.float64)
    out = foot_skate(s, t, robot, female)
    assert out["source"] == pytest.approx(0.0)
    assert out["feet"]["Foot.L"]["target"] == pytest.approx(1.0, rel=1e-6)
    assert out["feet"]["Foot.L"]["planted_frames"] == f - 1
    assert is_loop(torch.zeros(4, 3, 3)) and not is_loop(torch.arange(12.0).reshape(4, 1, 3).expand(4, 3, 3))


def test_stack_rows_and_three_quarter_view():
    from torchretarget.render.mesh3d import stack_rows, view_rotation
    a = np.zeros((3, 10, 20, 3), np.uint8)
    b = np.full((3, 6, 12, 3), 7, np.uint8)
    out = stack_rows([a, b], gap=2)
    assert out.shape == (3, 18, 20, 3)
    assert (out[:, 12:, :12] == 7).all() and (out[:, 12:, 12:] == 255).all() and (out[:, 10:12] == 255).all()
    r = view_rotation("three_quarter")
    # the camera looks along -z: +x and +z both face it, halfway round
    assert r[2] @ np.array([1.0, 0, 0]) == pytest.approx(r[2] @ np.array([0, 0, 1.0]), abs=1e-9)
    assert r[2] @ np.array([1.0, 0, 0]) > 0.5


@pytest.mark.slow
def test_default_curves_follow_the_source_spans(pair):
    # issue 13's span target on a short Walking clip with the defaults (chooser with a soft hold, the
    # redundant root held): no shared rotation spans more than its source counterpart's + 0.35 rad
    robot, female = pair
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RetargetWarning)
        res = retarget_rig(robot, female, animation="Walking", stop=8, solve_first_frame=True, progress=False)
    ranges = res.metrics["parameter_ranges"]
    assert ranges["worst_rotation_excess"] <= 0.35, ranges["worst_rotation_parameter"]
    assert all(ranges["spans"][f"Bone.{c}"][1] == 0.0 for c in ("rx", "ry", "rz"))  # held: no root/body yaw pair
    assert res.metrics["recovery"]["vertex_error"]["max_relative"] < 0.04


@pytest.mark.slow
def test_reweighted_rounds_hold_the_chooser_and_a_chest_pull_changes_the_desired_chest(pair):
    robot, female = pair
    kw = dict(animation="Walking", stop=6, solve_first_frame=True, progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RetargetWarning)
        plain = retarget_rig(robot, female, **kw)
        rw = retarget_rig(robot, female, recovery=RetargetRecoveryOptions(reweight=2), **kw)
        pulled = retarget_rig(robot, female, skin_pull_joints={"Torso": 1.0, "Shoulder.*": 1.0}, **kw)
    held = rw.metrics["recovery"]["parameters"]["held_on_clip"]
    assert "Torso.rz" in held and "Abdomen.rz" in held
    # the rounds move only what the source moves: the held ones stay at the plain solve's values (frame 0 is
    # settled after the clip from the clip's frame 1, which the rounds moved: its soft hold moves them a little)
    k = [rw.names.index(n) for n in held]
    assert torch.allclose(rw.params[1:, k], plain.params[1:, k], atol=1e-9)
    assert float((rw.params[0, k] - plain.params[0, k]).abs().max()) < 0.01
    worst = lambda r: r.metrics["recovery"]["vertex_error"]["max_relative"]  # noqa: E731
    assert worst(rw) < worst(plain)
    # the pull changes the chest's desired vertices, not the legs' (a joint the pull does not name)
    w = female._weights.double()
    names = [female.skeleton.names[int(j)] for j in female._infl_nodes]
    main = [names[int(i)] for i in w.argmax(1)]
    chest = torch.tensor([m in ("Torso", "Shoulder.L", "Shoulder.R") for m in main])
    foot = torch.tensor([m.startswith("Foot") for m in main])
    d = pulled.desired - plain.desired
    # the body is one piece placed by its centroid: the whole of it shifts a little; the chest changes shape
    moved = (d - d[:, foot].mean(1, keepdim=True)).norm(dim=-1).amax(0)
    assert float(moved[chest].max()) > 10 * float(moved[foot].max())


@pytest.mark.slow
def test_stretch_bounded_pull_scales_the_chest_pull_per_clip(pair):
    robot, female = pair
    kw = dict(animation="Walking", stop=4, solve_first_frame=True, progress=False,
              skin_pull_joints={"Torso": 0.35, "Shoulder.*": 0.35, "UpperLeg.*": 0.08})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RetargetWarning)
        tight = retarget_rig(robot, female, skin_pull_stretch=1e-6, **kw)  # no room: the pulls as given
        loose = retarget_rig(robot, female, skin_pull_stretch=1e3, **kw)   # every rung within
        kw["skin_pull_joints"] = {"Torso": 1.05, "Shoulder.*": 1.05, "UpperLeg.*": 0.08}  # x3 by hand
        by_hand = retarget_rig(robot, female, **kw)
    t, lo = tight.metrics["transfer"], loose.metrics["transfer"]
    assert t["skin_pull"]["scale"] == 1.0 and len(t["skin_pull"]["tried"]) == 1
    # the chosen rung's stretch is the one metrics.json reports for the desired meshes
    ratio = t["edge_stretch"]["p95"] / t["source_edge_stretch"]["p95"]
    assert t["skin_pull"]["tried"][0]["stretch_ratio"] == pytest.approx(ratio, rel=1e-5)
    assert lo["skin_pull"]["scale"] == 3.0
    assert [r["scale"] for r in lo["skin_pull"]["tried"]] == [1.0, 1.5, 2.0, 2.5, 3.0]
    assert torch.allclose(loose.desired, by_hand.desired, atol=1e-6)
    assert not torch.allclose(loose.desired, tight.desired, atol=1e-4)
    assert by_hand.metrics["transfer"]["skin_pull"] is None
