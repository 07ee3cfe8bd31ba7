"""The differentiable rig: rotations, FK, LBS, bind pose, controllers, animations, bad input."""
import math

import numpy as np
import pytest
import torch

from torchretarget.core.errors import ConfigError, InputError
from torchretarget.io.gltf import load_gltf, quat_to_matrix, sample_pose, trs_matrix
from torchretarget.rig import Skeleton, linear_blend_skinning, load_rig, sample_animation
from torchretarget.rig.rotations import (axis_angle_to_matrix, matrix_to_axis_angle, matrix_to_quaternion,
                                         quaternion_to_matrix, unwrap_axis_angle)
from torchretarget.synthetic.rig import rigged_cylinder_glb

RIGGED = ("CesiumMan.glb", "RiggedSimple.glb", "Fox.glb")


@pytest.fixture(scope="module")
def cylinder(tmp_path_factory):
    return rigged_cylinder_glb(tmp_path_factory.mktemp("rig") / "cylinder.glb")


# ---- rotations -----------------------------------------------------------------------------------

def test_axis_angle_closed_form_and_inverse():
    r = axis_angle_to_matrix(torch.tensor([0.0, 0.0, math.pi / 2], dtype=torch.float64))
    assert torch.allclose(r, torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=torch.float64), atol=1e-12)
    v = torch.randn(100, 3, dtype=torch.float64)
    v = v / v.norm(dim=-1, keepdim=True) * torch.rand(100, 1, dtype=torch.float64) * 3.0
    r = axis_angle_to_matrix(v)
    assert torch.allclose(r.transpose(-1, -2) @ r, torch.eye(3, dtype=torch.float64).expand(100, 3, 3), atol=1e-12)
    assert torch.allclose(matrix_to_axis_angle(r), v, atol=1e-9)
    q = matrix_to_quaternion(r)
    assert torch.allclose(quaternion_to_matrix(q), r, atol=1e-12)
    assert torch.allclose(torch.tensor(quat_to_matrix(q.numpy())), r, atol=1e-12)


def test_axis_angle_gradient_is_finite_and_correct_at_zero():
    v = torch.zeros(1, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(axis_angle_to_matrix, (v,))
    v2 = torch.tensor([[0.3, -0.2, 0.5]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(axis_angle_to_matrix, (v2,))


def test_unwrap_keeps_rotation_and_removes_the_jump():
    axis = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    angles = torch.linspace(2.8, 3.5, 8, dtype=torch.float64)
    raw = matrix_to_axis_angle(axis_angle_to_matrix(angles[:, None] * axis))  # wraps past pi
    assert (raw[1:] - raw[:-1]).norm(dim=-1).max() > 1.0
    un = unwrap_axis_angle(raw)
    assert (un[1:] - un[:-1]).norm(dim=-1).max() < 0.2
    assert torch.allclose(axis_angle_to_matrix(un), axis_angle_to_matrix(raw), atol=1e-9)


# ---- FK and LBS ----------------------------------------------------------------------------------

def test_forward_kinematics_matches_a_loop():
    parents = [-1, 0, 1, 1, 0, 4]
    n = len(parents)
    t = torch.randn(n, 3, dtype=torch.float64)
    r = axis_angle_to_matrix(torch.randn(n, 3, dtype=torch.float64))
    s = torch.rand(n, 3, dtype=torch.float64) + 0.5
    sk = Skeleton([f"j{i}" for i in range(n)], parents, t, r, s)
    rot = axis_angle_to_matrix(torch.randn(2, n, 3, dtype=torch.float64))
    tr = torch.randn(2, n, 3, dtype=torch.float64)
    lin, wt = sk.forward_kinematics(rot, tr)
    lin2, wt2 = sk.forward_kinematics_levels(rot, tr)
    assert torch.allclose(lin, lin2) and torch.allclose(wt, wt2)
    for b in range(2):
        world = [None] * n
        for i in range(n):
            m = torch.eye(4, dtype=torch.float64)
            m[:3, :3] = rot[b, i] * s[i][None, :]
            m[:3, 3] = tr[b, i]
            world[i] = m if parents[i] < 0 else world[parents[i]] @ m
            assert torch.allclose(lin[b, i], world[i][:3, :3], atol=1e-12)
            assert torch.allclose(wt[b, i], world[i][:3, 3], atol=1e-12)


def test_lbs_identity_and_naive_reference():
    v = torch.randn(50, 3, dtype=torch.float64)
    w = torch.rand(50, 4, dtype=torch.float64)
    w = w / w.sum(1, keepdim=True)
    ident = torch.eye(3, 4, dtype=torch.float64).expand(2, 4, 3, 4)
    assert torch.allclose(linear_blend_skinning(v, w, ident), v.expand(2, 50, 3), atol=1e-12)
    m = torch.randn(2, 4, 3, 4, dtype=torch.float64)
    out = linear_blend_skinning(v, w, m)
    for b in range(2):
        for i in range(0, 50, 7):
            ref = sum(w[i, g] * (m[b, g, :, :3] @ v[i] + m[b, g, :, 3]) for g in range(4))
            assert torch.allclose(out[b, i], ref, atol=1e-12)
    with pytest.raises(InputError, match="weights"):
        linear_blend_skinning(v, w[:10], m)


# ---- the rig on the synthetic model ----------------------------------------------------------------

def test_zero_params_give_the_bind_pose(cylinder):
    rig = load_rig(cylinder, dtype=torch.float64)
    model = load_gltf(cylinder)
    out = rig.forward(rig.default_params())
    assert out.vertices.shape == (1, rig.n_vertices, 3) and out.joints.shape == (1, 3, 3)
    stored = torch.tensor(model.mesh_nodes[0].primitives[0].positions)
    assert torch.allclose(out.vertices[0], stored, atol=1e-6)
    assert torch.allclose(out.joints[0, :, 1], torch.tensor([0.0, 1.0, 2.0], dtype=torch.float64), atol=1e-6)
    assert rig.param_names[:3] == ["Base.tx", "Base.ty", "Base.tz"]
    assert "Cylinder.morph.Bulge" in rig.param_names and rig.n_params == 3 + 9 + 1
    assert torch.equal(rig.bone_pairs, torch.tensor([[0, 1], [1, 2]]))


def test_autograd_gradients_pass_gradcheck(cylinder):
    rig = load_rig(cylinder, dtype=torch.float64)
    p = (rig.default_params() + 0.2 * torch.randn(rig.n_params, dtype=torch.float64))[None]
    p[0, -1] = 0.4
    p.requires_grad_(True)
    weights = torch.randn(rig.n_vertices, 3, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda x: (rig.forward(x).vertices * weights).sum(-1), (p,), atol=1e-6)


def test_animation_params_reproduce_the_exact_animation(cylinder):
    rig = load_rig(cylinder, dtype=torch.float64)
    params, verts = sample_animation(cylinder, fps=24, rig=rig)
    assert params.shape == (49, rig.n_params) and verts.shape == (49, rig.n_vertices, 3)
    exact, pose = rig.pose_from_animation(None, fps=24)
    assert torch.allclose(verts, exact.vertices, atol=1e-9)
    # the motion is not trivial
    assert (verts - verts[:1]).abs().max() > 0.1 * rig.diagonal


def test_exact_animation_matches_a_naive_gltf_evaluation(cylinder):
    rig = load_rig(cylinder, dtype=torch.float64)
    model = load_gltf(cylinder)
    times = np.array([0.0, 0.37, 1.2])
    pose = sample_pose(model, 0, times=times)
    exact, _ = rig.pose_from_animation(0, times=times)
    _naive_compare(model, pose, exact.vertices.numpy(), rig)


def _naive_compare(model, pose, verts, rig):
    """World matrices by a loop over nodes, then per-vertex LBS with normalised weights."""
    for f in range(len(pose.times)):
        local = trs_matrix(pose.translation[f], pose.rotation[f], pose.scale[f])
        world = np.zeros_like(local)
        for i in model.order:
            p = model.parents[i]
            world[i] = local[i] if p < 0 else world[p] @ local[i]
        for node, start, end in rig.mesh_ranges:
            mn = next(m for m in model.mesh_nodes if m.node == node)
            if mn.skin is None:
                continue
            skin = model.skins[mn.skin]
            base = np.concatenate([p.positions + np.tensordot(pose.weights[node][f], p.targets, 1)
                                   if p.targets.shape[0] else p.positions for p in mn.primitives])
            jj = np.concatenate([p.joints for p in mn.primitives])
            ww = np.concatenate([p.weights for p in mn.primitives])
            for i in range(0, end - start, max(1, (end - start) // 40)):
                m = sum(ww[i, k] * world[skin.joints[jj[i, k]]] @ skin.inverse_bind[jj[i, k]]
                        for k in range(ww.shape[1])) / ww[i].sum()
                ref = m[:3, :3] @ base[i] + m[:3, 3]
                assert np.allclose(verts[f, start + i], ref, atol=1e-5 * rig.diagonal), (f, i)


# ---- controllers -------------------------------------------------------------------------------------

def test_controllers_yaml_fk_limits_aggregate_morph(cylinder, tmp_path):
    spec = tmp_path / "rig.yaml"
    spec.write_text(
        "controllers:\n"
        "  - {type: translation, joint: Base, axes: xz}\n"
        "  - {type: fk, joint: Middle, axes: z, limits_deg: [[-45, 90]]}\n"
        "  - {type: aggregate, name: curl, axis: [0, 0, 1], joints: {Middle: 1.0, Tip: 0.5}}\n"
        "  - {type: morph, node: Cylinder}\n")
    rig = load_rig(cylinder, spec, dtype=torch.float64)
    assert rig.param_names == ["Base.tx", "Base.tz", "Middle.rz", "curl", "Cylinder.morph.Bulge"]
    assert rig.controllers["curl"] == [3]
    assert math.isclose(float(rig.lower[2]), math.radians(-45)) and math.isclose(float(rig.upper[2]), math.radians(90))
    # aggregate: curl = a rotates Middle by a and Tip by a/2 about z; the tip joint is then at a closed form
    a = 0.6
    p = torch.tensor([0.0, 0.0, 0.0, a, 0.0], dtype=torch.float64)
    j = rig.forward(p).joints[0]
    mid = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    tip = mid + torch.tensor([-math.sin(a), math.cos(a), 0.0], dtype=torch.float64)
    assert torch.allclose(j[1], mid, atol=1e-9) and torch.allclose(j[2], tip, atol=1e-9)
    # FK on the same joint composes with the aggregate
    p2 = torch.tensor([0.0, 0.0, 0.2, 0.4, 0.0], dtype=torch.float64)
    j2 = rig.forward(p2).joints[0]
    assert torch.allclose(j2[2], mid + torch.tensor([-math.sin(0.6), math.cos(0.6), 0.0], dtype=torch.float64),
                          atol=1e-9)
    # morph weight moves vertices only radially
    v0, v1 = rig.forward(torch.zeros(5, dtype=torch.float64)).vertices, rig.forward(
        torch.tensor([0, 0, 0, 0, 1.0], dtype=torch.float64)).vertices
    d = v1 - v0
    assert d.abs().max() > 0.05 and d[..., 1].abs().max() < 1e-9


def test_two_bone_ik_reaches_the_effector(cylinder, tmp_path):
    spec = tmp_path / "ik.yaml"
    spec.write_text("include_default: true\ncontrollers:\n"
                    "  - {type: two_bone_ik, name: arm, joints: [Base, Middle, Tip]}\n")
    rig = load_rig(cylinder, spec, dtype=torch.float64)
    names = rig.param_names
    assert names[-6:] == ["arm.x", "arm.y", "arm.z", "arm.pole_x", "arm.pole_y", "arm.pole_z"]
    p = rig.default_params()
    assert torch.allclose(rig.forward(p).joints, rig.forward(torch.zeros_like(p)).joints)
    offset = torch.tensor([0.6, -0.5, 0.3], dtype=torch.float64)
    p[names.index("arm.x"):names.index("arm.x") + 3] = offset
    j = rig.forward(p).joints[0]
    rest_tip = torch.tensor([0.0, 2.0, 0.0], dtype=torch.float64)
    assert torch.allclose(j[2], rest_tip + offset, atol=1e-6)
    # bone lengths are kept and the chain bends towards the pole
    assert math.isclose(float((j[1] - j[0]).norm()), 1.0, rel_tol=1e-9)
    assert math.isclose(float((j[2] - j[1]).norm()), 1.0, rel_tol=1e-9)
    p_pole = p.clone()
    p_pole[names.index("arm.pole_x"):names.index("arm.pole_x") + 3] = torch.tensor([0.0, 0.0, -5.0])
    j_pole = rig.forward(p_pole).joints[0]
    assert torch.allclose(j_pole[2], rest_tip + offset, atol=1e-6)
    assert float(j[1, 2]) > 0.3 and float(j_pole[1, 2]) < float(j[1, 2]) - 0.3  # the bend follows the pole


def test_bad_rig_files_name_the_key(cylinder, tmp_path):
    cases = [
        ("controllers:\n  - {type: fk, joint: Elbow}\n", "controllers[0].joint: no joint named 'Elbow'"),
        ("controllers:\n  - {type: fk, joint: Base, spin: 1}\n", "controllers[0].spin: unknown key"),
        ("controllers:\n  - {type: wobble, joint: Base}\n", "controllers[0].type"),
        ("controllers:\n  - {type: fk, joint: Base, axes: xw}\n", "controllers[0].axes"),
        ("controllers:\n  - {type: fk, joint: Base, axes: x, limits_deg: [[10, 20]]}\n", "contain 0"),
        ("controllers:\n  - {type: two_bone_ik, name: a, joints: [Base, Tip, Middle]}\n", "not a child"),
        ("controllers:\n  - {type: morph, node: Cylinder, targets: [Smile]}\n", "no morph target 'Smile'"),
        ("controls: []\n", "controls: unknown key"),
    ]
    for text, fragment in cases:
        path = tmp_path / "bad.yaml"
        path.write_text(text)
        with pytest.raises(ConfigError, match="bad.yaml") as err:
            load_rig(cylinder, path)
        assert fragment in str(err.value), (text, str(err.value))


def test_bad_params_and_files(cylinder, tmp_path):
    rig = load_rig(cylinder)
    with pytest.raises(InputError, match=r"expected shape \(13,\)"):
        rig.forward(torch.zeros(12))
    with pytest.raises(InputError, match="finite"):
        rig.forward(torch.full((13,), float("nan")))
    with pytest.raises(InputError, match="not found"):
        load_rig(tmp_path / "missing.glb")
    with pytest.raises(InputError, match="solve"):
        rig.resolve(["Elbow*"])
    assert rig.resolve(["Middle", "Tip.r?"]).tolist() == [6, 7, 8, 9, 10, 11]


# ---- real data -------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", RIGGED + ("RobotExpressive.glb", "QuaterniusCasualFemale.glb"))
def test_bind_pose_is_the_stored_mesh_on_real_files(shared_data, name):
    path = shared_data / "rigged" / name
    rig = load_rig(path, dtype=torch.float64)
    model = rig.model
    local = trs_matrix(model.rest_translation, model.rest_rotation, model.rest_scale)
    world = np.zeros_like(local)
    for i in model.order:
        p = model.parents[i]
        world[i] = local[i] if p < 0 else world[p] @ local[i]
    out = rig.forward(rig.default_params()).vertices[0].numpy()
    checked = 0
    for node, start, end in rig.mesh_ranges:
        mn = next(m for m in model.mesh_nodes if m.node == node)
        if mn.skin is None:
            continue
        stored = np.concatenate([p.positions for p in mn.primitives])
        expect = stored @ world[node][:3, :3].T + world[node][:3, 3]  # the mesh node's world transform
        assert np.abs(out[start:end] - expect).max() < 1e-5 * rig.diagonal
        checked += end - start
    assert checked > 0


def test_real_files_counts_and_joint_types(shared_data):
    rig = load_rig(shared_data / "rigged" / "CesiumMan.glb")
    # 19 FK joints + root translation (60), plus the translations (7 joints, root included) and
    # scales (2 joints) its walk drives
    assert (rig.n_vertices, rig.n_joints, rig.n_params) == (3273, 19, 84)
    assert {"Skeleton_torso_joint_2.tx", "leg_joint_L_2.sx"} <= set(rig.param_names)
    fox = load_gltf(shared_data / "rigged" / "Fox.glb")  # JOINTS_0 as unsigned short
    assert fox.mesh_nodes[0].primitives[0].joints.max() == 23
    robot = load_rig(shared_data / "rigged" / "RobotExpressive.glb")
    assert robot.n_vertices == 7214 and len(robot.morph_names) == 3
    assert "Torso" in robot.joint_names  # joints keep plain names when a mesh node shares them


@pytest.mark.parametrize("name", RIGGED)
def test_real_animation_matches_naive_evaluation(shared_data, name):
    path = shared_data / "rigged" / name
    rig = load_rig(path, dtype=torch.float64)
    model = rig.model
    anim = model.animations[0]
    times = np.linspace(anim.start, anim.end, 3)
    pose = sample_pose(model, 0, times=times)
    exact, _ = rig.pose_from_animation(0, times=times)
    _naive_compare(model, pose, exact.vertices.numpy(), rig)


def test_robot_morph_params_move_the_face(shared_data):
    rig = load_rig(shared_data / "rigged" / "RobotExpressive.glb")
    p = rig.default_params()
    name = [n for n in rig.param_names if n.endswith(".morph.Surprised")][0]
    p[rig.param_names.index(name)] = 1.0
    d = (rig.forward(p).vertices - rig.forward(rig.default_params()).vertices).norm(dim=-1)
    moved = d > 1e-6
    assert moved.any() and moved.float().mean() < 0.2  # only the head's primitives move


def test_scale_controller_scales_the_child_offset_in_closed_form(shared_data):
    path = shared_data / "rigged" / "RiggedSimple.glb"
    rig = load_rig(path, controllers={"controllers": [{"type": "fk", "joint": "Root"},
                                                      {"type": "scale", "joint": "Root.001", "axes": "y"}]},
                   dtype=torch.float64)
    assert rig.param_names == ["Root.rx", "Root.ry", "Root.rz", "Root.001.sy"]
    sk = rig.skeleton
    j = sk.names.index("Root.001")
    c = sk.names.index("Root.002")
    lin0, wt0 = sk.forward_kinematics(sk.rest_rotation[None], sk.rest_translation[None])
    p = rig.default_params()
    p[3] = 0.5  # local scale 1.5 x rest along y
    rot, tr, _ = rig.local_transforms(p)
    assert torch.allclose(rot[0, j], sk.rest_rotation[j]) and torch.allclose(tr[0, j], sk.rest_translation[j])
    _, wt = sk.forward_kinematics(rot * rig.local_transforms(p)[2][..., None, :] / sk.rest_scale[None, :, None, :], tr)
    expect = wt0[0, j] + lin0[0, j] @ (torch.tensor([1.0, 1.5, 1.0], dtype=torch.float64) * sk.rest_translation[c])
    assert torch.allclose(wt[0, c], expect, atol=1e-9)
    assert torch.allclose(rig.forward(p).joints[0, rig.joint_names.index("Root.002")], expect, atol=1e-9)


def test_a_restricted_rig_still_warns_about_dropped_channels(shared_data):
    from torchretarget.core.errors import RetargetWarning
    from torchretarget.rig import sample_animation
    path = shared_data / "rigged" / "CesiumMan.glb"
    rig = load_rig(path, controllers={"controllers": [{"type": "fk", "joint": "Skeleton_torso_joint_1"}]})
    with pytest.warns(RetargetWarning, match=r"dropped: .*Skeleton_torso_joint_1\.translation"):
        sample_animation(path, rig=rig)
