"""task: rig_retarget and torchretarget.retarget_rig: motion transfer, then rig parameter recovery."""
from __future__ import annotations

import json
import pathlib
import warnings

import numpy as np
import pytest
import torch

from torchretarget.cli import main
from torchretarget.config.deformation_transfer import DTWeightsSection
from torchretarget.config.rig_retarget import RetargetRecoveryOptions, TransferOptions
from torchretarget.core.errors import InputError, RetargetWarning
from torchretarget.io.mesh import write_obj
from torchretarget.pipelines.rig_retarget import retarget_rig
from torchretarget.recover import first_frame_params
from torchretarget.rig import load_rig
from torchretarget.transfer import shared_joint_markers

# E5 off: a per-frame transfer (the identity and the mesh-sequence tests compare single frames)
NO_E5 = TransferOptions(weights=DTWeightsSection(w5=0.0))

ROOT = pathlib.Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "configs" / "rig_retarget_robot_to_female.yaml"


@pytest.fixture(scope="module")
def rigs():
    data = ROOT.parent / "shared" / "data" / "rigged"
    if not (data / "RobotExpressive.glb").is_file() or not (data / "QuaterniusCasualFemale.glb").is_file():
        pytest.skip(f"real data folder {data} is absent")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RetargetWarning)
        return {"robot": load_rig(data / "RobotExpressive.glb"),
                "female": load_rig(data / "QuaterniusCasualFemale.glb"),
                "cesium": load_rig(data / "CesiumMan.glb")}


def _bone_lengths(rig, joints):
    p = rig.bone_pairs
    return (joints[..., p[:, 1], :] - joints[..., p[:, 0], :]).norm(dim=-1)


def test_robot_to_female_recovered_rig_follows_transfer(rigs, shared_data):
    robot, female = rigs["robot"], rigs["female"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RetargetWarning)
        # the thesis's energy (every parameter, no prior): the figures below were measured with it
        res = retarget_rig(robot, female, animation="Walking", stop=6, solve_first_frame=True,
                           recovery=RetargetRecoveryOptions(parameters="all", prior=0.0), progress=False)
    assert res.params.shape == (6, female.n_params) and res.names == female.param_names
    assert res.desired.shape == res.recovered.shape == (6, female.n_vertices, 3)
    # the recovered meshes are the rig's meshes for the returned parameters
    with torch.no_grad():
        out = female.forward(res.params)
    assert torch.allclose(out.vertices, res.recovered, atol=1e-5 * female.diagonal)
    # close to the deformation-transfer meshes, relative to the bounding-box diagonal (measured on
    # 12 frames: mean 0.31 %, 99th percentile 2.1 %, max 5.6 %, the worst on the hair and hands)
    err = (res.recovered - res.desired).norm(dim=-1) / female.diagonal
    assert float(err.mean()) < 0.01
    assert float(torch.quantile(err.flatten(), 0.99)) < 0.04
    assert float(err.max()) < 0.10
    assert abs(res.metrics["recovery"]["vertex_error"]["mean_relative"] - float(err.mean())) < 1e-4
    # bone lengths hold (Eu, wu = 5000) against the first frame
    lengths = _bone_lengths(female, out.joints)
    rel = (lengths - lengths[:1]).abs() / lengths[:1].clamp_min(1e-9)
    assert float(rel.max()) < 1e-3
    # the motion was transferred, and the rig performs it: the target moves, as the desired meshes do
    des_motion = (res.desired - res.desired[:1]).norm(dim=-1).mean(-1)
    rec_motion = (res.recovered - res.recovered[:1]).norm(dim=-1).mean(-1)
    assert float(des_motion[-1]) > 0.005 * female.diagonal
    assert torch.allclose(rec_motion[1:], des_motion[1:], rtol=0.5)


def test_identity_retarget_reproduces_own_animation(rigs, shared_data):
    rig = rigs["cesium"]
    truth = rig.params_from_animation(None, fps=30.0, warn=False)
    # the per-triangle transfer alone (skin_blend=False): the skin blend replaces the gradients across
    # joints by the weights' blend, not the rig's own LBS gradients (measured 2.7 % of the diagonal here)
    res = retarget_rig(rig, rig, None, truth[0], stop=6, transfer=NO_E5, progress=False, skin_blend=False)
    diag = rig.diagonal
    # markers from every joint onto the same mesh: the transfer is the identity
    assert torch.equal(res.markers[:, 0], res.markers[:, 1])
    assert float((res.desired - res.source).norm(dim=-1).max()) < 1e-4 * diag
    assert float((res.recovered - res.source).norm(dim=-1).max()) < 0.01 * diag  # measured 0.2 %
    # the source really moves, so the comparison says something
    assert float((res.source - res.source[:1]).norm(dim=-1).max()) > 0.05 * diag


def test_mesh_sequence_source(rigs, shared_data, tmp_path):
    rig = rigs["cesium"]
    truth = rig.params_from_animation(None, fps=30.0, warn=False)[:4]
    with torch.no_grad():
        poses = rig.forward(truth).vertices
        ref = rig.forward(rig.default_params()).vertices[0]
    for i in range(4):
        write_obj(tmp_path / "seq" / f"pose_{i}.obj", poses[i], rig.faces)
    write_obj(tmp_path / "ref.obj", ref, rig.faces)
    markers = shared_joint_markers(rig, rig)
    res = retarget_rig(tmp_path / "seq", rig, markers, truth[0], source_reference=tmp_path / "ref.obj",
                       transfer=NO_E5, progress=False)
    assert res.params.shape == (4, rig.n_params)
    assert float((res.recovered - poses).norm(dim=-1).max()) < 0.01 * rig.diagonal
    with pytest.raises(InputError, match="markers"):
        retarget_rig(tmp_path / "seq", rig, None, progress=False)


def test_shared_joint_markers_pair_like_named_regions(rigs, shared_data):
    robot, female = rigs["robot"], rigs["female"]
    m = shared_joint_markers(robot, female)
    assert m.shape[1] == 2 and m.shape[0] >= 3 * 20
    assert len(set(m[:, 0].tolist())) == m.shape[0] and len(set(m[:, 1].tolist())) == m.shape[0]
    assert int(m[:, 0].max()) < robot.n_vertices and int(m[:, 1].max()) < female.n_vertices
    # each pair lies nearest to the same-named joint on both characters (naive loop)
    shared = [n for n in female.joint_names if n in robot.joint_names]
    with torch.no_grad():
        rs, fs = robot.forward(robot.default_params()), female.forward(female.default_params())
    rj = rs.joints[0][[robot.joint_names.index(n) for n in shared]]
    fj = fs.joints[0][[female.joint_names.index(n) for n in shared]]
    same = 0
    for s, t in m.tolist():
        same += int((rs.vertices[0, s] - rj).norm(dim=-1).argmin() == (fs.vertices[0, t] - fj).norm(dim=-1).argmin())
    assert same >= 0.9 * m.shape[0]
    nearest_only = shared_joint_markers(robot, female, directions=False)
    assert 3 <= nearest_only.shape[0] <= len(shared) < m.shape[0]


def test_first_frame_params_errors(rigs, shared_data):
    rig = rigs["female"]
    p = first_frame_params(rig, {"Head.rx": 0.2})
    assert float(p[rig.param_names.index("Head.rx")]) == pytest.approx(0.2)
    assert torch.equal(first_frame_params(rig, None), rig.default_params())
    with pytest.raises(InputError, match="Head.rxx.*did you mean Head.rx"):
        first_frame_params(rig, {"Head.rxx": 0.2})
    with pytest.raises(InputError, match="Head.rx.*missing"):
        first_frame_params(rig, {"Head.rx": None})
    with pytest.raises(InputError, match=f"expected {rig.n_params} values"):
        first_frame_params(rig, torch.zeros(rig.n_params - 1))


def test_cli_run_writes_every_output(shared_data, tmp_path):
    out = tmp_path / "run"
    status = main(["run", str(EXAMPLE), "--out", str(out), "--set", "source.stop=4", "--set", "output.gif_size=40",
                   "--set", "first_frame.solve=false", "--set", "output.max_curves=6", "--set", "run.progress=false"])
    assert status == 0
    for name in ("rig_params.json", "transfer.npz", "retargeted.glb", "metrics.json", "param_curves.png",
                 "side_by_side.gif", "config.yaml", "run.json"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    params = json.loads((out / "rig_params.json").read_text())
    values = np.asarray(params["values"])
    assert values.shape == (4, len(params["names"])) and params["fps"] == 30.0
    with np.load(out / "transfer.npz") as z:
        assert z["desired"].shape == z["recovered"].shape == (4, 8958, 3)
        assert z["faces"].shape[1] == 3 and int(z["faces"].max()) < 8958
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["recovery"]["bone_length_error"]["max_relative"] < 1e-3
    assert 0 < metrics["recovery"]["vertex_error"]["mean_relative"] < 0.02
    from torchretarget.io.gltf import load_gltf, sample_pose
    glb = load_gltf(out / "retargeted.glb")
    pose = sample_pose(glb, "retargeted", fps=30.0)
    assert len(pose.times) == 4
    import imageio.v3 as iio
    gif = iio.imread(out / "side_by_side.gif")
    assert gif.shape[0] == 4
    assert gif.shape[1] == 2 * 40 + 4  # two rows: front, then side (output.second_view), 4 px apart


def _config(tmp_path, **sections) -> pathlib.Path:
    import yaml
    rigged = (ROOT.parent / "shared" / "data" / "rigged").resolve()
    data = {"task": "rig_retarget", "source": {"path": str(rigged / "CesiumMan.glb"), "stop": 3},
            "target": {"path": str(rigged / "CesiumMan.glb")},
            "output": {"gif": False, "curves": False, "glb": False}, "run": {"progress": False}}
    for key, value in sections.items():
        data.setdefault(key, {}).update(value)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize("sections, fragment", [
    ({"first_frame": {"values": {"Skeleton_torso_joint_1.rxx": 0.1}}}, "first_frame.values.Skeleton_torso_joint_1.rxx"),
    ({"first_frame": {"values": {"Skeleton_torso_joint_1.rx": None}}}, "first_frame.values.Skeleton_torso_joint_1.rx"),
    ({"first_frame": {"values": {"Skeleton_torso_joint_1.rx": 100.0}}}, "outside its bounds"),
    ({"markers": {"pairs": [[0, 0], [1, 1], [2, 99999]]}}, "target vertex 99999"),
    ({"source": {"path": "/nonexistent/nothing.glb"}}, "nothing.glb"),
    ({"target": {"path": "/nonexistent/target.glb"}}, "target.glb"),
])
def test_cli_bad_input_exits_2_and_leaves_nothing(shared_data, tmp_path, capsys, sections, fragment):
    cfg = _config(tmp_path, **sections)
    out = tmp_path / "out"
    status = main(["run", str(cfg), "--out", str(out)])
    err = capsys.readouterr().err
    assert status == 2
    assert fragment in err
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if "partial" in p.name]
