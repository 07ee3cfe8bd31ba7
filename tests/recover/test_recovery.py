"""Rig parameter recovery: bounds, energy normalisation, ground truth on synthetic and real rigs."""
import math
import warnings

import pytest
import torch

from torchretarget import recover_rig_params
from torchretarget.core.errors import InputError, RetargetWarning
from torchretarget.recover import RecoveryEnergy, SoftBounds
from torchretarget.rig import BlackBoxRig, load_rig, sample_animation
from torchretarget.synthetic.rig import rigged_cylinder_glb


@pytest.fixture(scope="module")
def cyl(tmp_path_factory):
    path = rigged_cylinder_glb(tmp_path_factory.mktemp("rec") / "c.glb")
    rig = load_rig(path)
    params, verts = sample_animation(path, rig=rig)
    return rig, params, verts


def bone_lengths(rig, params):
    j = rig.forward(params).joints
    return (j[:, rig.bone_pairs[:, 1]] - j[:, rig.bone_pairs[:, 0]]).norm(dim=-1)


def check_ground_truth(rig, params, verts, res, tol=0.005):
    assert res.params.shape == params.shape
    assert torch.equal(res.params[0], params[0])
    assert res.relative_error.max() < tol, res.relative_error
    # the relative error is what it claims: recompute it here
    v = rig.forward(res.params).vertices
    err = (v - verts).norm(dim=-1).max(-1).values / rig.diagonal
    assert torch.allclose(err, res.relative_error, atol=1e-5)
    if len(rig.bone_pairs):
        lengths = bone_lengths(rig, res.params)
        assert ((lengths - lengths[:1]).abs() / lengths[:1].clamp_min(1e-9)).max() < 0.005
    assert (res.iterations[1:] >= 0).all() and res.iterations.sum() > 0


# ---- closed forms ---------------------------------------------------------------------------------

def test_soft_bounds_identity_inside_never_outside_and_invertible():
    lo = torch.tensor([-1.0, 0.0, -math.inf, -math.inf], dtype=torch.float64)
    hi = torch.tensor([1.0, 1.0, 2.0, math.inf], dtype=torch.float64)
    b = SoftBounds(lo, hi, torch.ones(4, dtype=torch.float64))
    x = torch.tensor([0.3, 0.5, 0.0, -7.0], dtype=torch.float64)
    assert torch.equal(b.to_params(x), x)  # the inner 80 % is the identity
    big = torch.linspace(-50, 50, 1001, dtype=torch.float64)[:, None].expand(-1, 4)
    p = b.to_params(big)
    assert (p >= lo).all() and (p <= hi).all()
    assert (p[1:] >= p[:-1]).all()  # monotone
    inside = torch.tensor([0.95, 0.02, 1.9, 3.0], dtype=torch.float64)
    assert torch.allclose(b.to_params(b.to_free(inside, inset=1e-6)), inside, atol=1e-9)
    # continuous first derivative at the knee (hi - margin = 0.8)
    u = torch.tensor([0.8 - 1e-7, 0.8 + 1e-7], dtype=torch.float64, requires_grad=True)
    b1 = SoftBounds(lo[:1].expand(2), hi[:1].expand(2), torch.ones(2, dtype=torch.float64))
    g, = torch.autograd.grad(b1.to_params(u).sum(), u)
    assert torch.allclose(g, torch.ones(2, dtype=torch.float64), atol=1e-6)


def test_energy_is_normalised_by_the_diagonal(cyl):
    rig, params, _ = cyl
    en = RecoveryEnergy(rig, params[0])
    out = rig.forward(params[:1])
    shifted = out.vertices + torch.tensor([rig.diagonal / 100.0, 0.0, 0.0])  # 1 % of the diagonal
    t = en.terms(out, params[:1], shifted, prev=params[:1] + 0.1)
    assert torch.allclose(t["Em"], torch.ones(1), rtol=1e-4)
    assert torch.allclose(t["Eu"], torch.zeros(1), atol=1e-8)
    expect_es = ((0.1 / rig.param_scale) ** 2).sum()
    assert torch.allclose(t["Es"], expect_es[None], rtol=1e-4)
    # the same motion on a mesh 1000x larger gives the same energies
    big = out.vertices * 1000
    en.length *= 1000
    t2 = en.terms(type(out)(big, out.joints * 1000), params[:1], shifted * 1000)
    assert torch.allclose(t2["Em"], t["Em"], rtol=1e-4)
    total = en.total(out, params[:1], shifted, wu=5000, ws=0.01, prev=params[:1], next=params[:1] + 1.0, alpha=0.25)
    t3 = en.terms(out, params[:1], shifted, prev=params[:1], next=params[:1] + 1.0)
    assert torch.allclose(total, t3["Em"] + 0.01 * 0.75 * t3["Eb"], rtol=1e-5)


# ---- synthetic ground truth ---------------------------------------------------------------------------

def test_recovers_the_synthetic_animation(cyl):
    rig, params, verts = cyl
    res = recover_rig_params(rig, verts, params[0], progress=False)
    check_ground_truth(rig, params, verts, res)
    assert (res.params - params).abs().max() < 0.05  # the parameters themselves, not only the mesh
    assert res.evaluations.sum() >= res.iterations.sum()


def test_clip_mode_solves_all_frames_together(cyl):
    rig, params, verts = cyl
    res = recover_rig_params(rig, verts[:12], params[0], mode="clip", progress=False)
    check_ground_truth(rig, params[:12], verts[:12], res)


def test_held_parameters_do_not_move(cyl):
    rig, params, verts = cyl
    first = params[0].clone()
    res = recover_rig_params(rig, verts[:8], first, solve=["Middle", "Tip.r*"], progress=False)
    held = [i for i in range(rig.n_params) if i not in res.solved.tolist()]
    assert res.solved.tolist() == list(range(6, 12))
    assert torch.equal(res.params[:, held], first[held].expand(8, -1))
    assert (res.params[1:, 6:12] - first[6:12]).abs().max() > 1e-3  # the solved ones did move


def test_warm_start_previous_and_no_preconditioning_also_converge(cyl):
    rig, params, verts = cyl
    res = recover_rig_params(rig, verts[:6], params[0], warm_start="previous", precondition=False, progress=False)
    check_ground_truth(rig, params[:6], verts[:6], res)


def test_blackbox_rig_reaches_the_same_error(cyl):
    rig, params, verts = cyl

    def fn(p):
        with torch.no_grad():
            out = rig.forward(torch.as_tensor(p, dtype=torch.float32))
        return out.vertices.double().numpy(), out.joints.double().numpy()

    bb = BlackBoxRig(fn, rig.param_names, rig.default_params(), rig.lower, rig.upper, batched=True,
                     param_scale=rig.param_scale, bone_pairs=rig.bone_pairs, step=1e-3, dtype=torch.float32)
    a = recover_rig_params(rig, verts[:6], params[0], progress=False)
    b = recover_rig_params(bb, verts[:6], params[0], progress=False)
    assert b.relative_error.max() < 0.005
    assert b.relative_error.max() < 2 * a.relative_error.max() + 1e-3


def test_bad_input_is_refused(cyl):
    rig, params, verts = cyl
    with pytest.raises(InputError, match=r"desired_vertices: expected shape Fx130x3"):
        recover_rig_params(rig, verts[:, :100], params[0], progress=False)
    bad = verts[:3].clone()
    bad[1, 5, 0] = float("inf")
    with pytest.raises(InputError, match="desired_vertices: expected finite"):
        recover_rig_params(rig, bad, params[0], progress=False)
    with pytest.raises(InputError, match="first_params: expected 13 values"):
        recover_rig_params(rig, verts[:3], params[0, :5], progress=False)
    outside = params[0].clone()
    outside[-1] = 3.0
    with pytest.raises(InputError, match="Cylinder.morph.Bulge = 3 is outside"):
        recover_rig_params(rig, verts[:3], outside, progress=False)
    with pytest.raises(InputError, match="solve: 'Knee'"):
        recover_rig_params(rig, verts[:3], params[0], solve=["Knee"], progress=False)
    with pytest.raises(InputError, match="mode"):
        recover_rig_params(rig, verts[:3], params[0], mode="batch", progress=False)


# ---- real data ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name,animation,stride", [("CesiumMan.glb", None, 2), ("Fox.glb", "Walk", 2),
                                                    ("RiggedSimple.glb", None, 6)])
def test_recovers_real_animations(shared_data, name, animation, stride):
    path = shared_data / "rigged" / name
    rig = load_rig(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RetargetWarning)  # translation channels the default rig lacks
        params, verts = sample_animation(path, animation, rig=rig)
    params, verts = params[::stride][:10], verts[::stride][:10]
    res = recover_rig_params(rig, verts, params[0], progress=False)
    check_ground_truth(rig, params, verts, res)


def test_blackbox_matches_on_cesium_man(shared_data):
    path = shared_data / "rigged" / "CesiumMan.glb"
    rig = load_rig(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RetargetWarning)
        params, verts = sample_animation(path, rig=rig)
    params, verts = params[:6:2], verts[:6:2]

    def fn(p):
        with torch.no_grad():
            out = rig.forward(torch.as_tensor(p, dtype=torch.float32))
        return out.vertices.double().numpy(), out.joints.double().numpy()

    bb = BlackBoxRig(fn, rig.param_names, rig.default_params(), rig.lower, rig.upper, batched=True,
                     param_scale=rig.param_scale, bone_pairs=rig.bone_pairs, step=1e-3, dtype=torch.float32)
    res = recover_rig_params(bb, verts, params[0], progress=False)
    assert res.relative_error.max() < 0.005
    ref = recover_rig_params(rig, verts, params[0], progress=False)
    assert res.relative_error.max() < 2 * ref.relative_error.max() + 1e-3


def test_recovers_a_rig_with_ik_and_aggregate_controllers(cyl, tmp_path):
    rig0, _, _ = cyl
    spec = tmp_path / "rig.yaml"
    spec.write_text("controllers:\n"
                    "  - {type: translation, joint: Base}\n"
                    "  - {type: aggregate, name: twist, axis: [0, 1, 0], joints: {Base: 1.0, Middle: 0.5}}\n"
                    "  - {type: two_bone_ik, name: reach, joints: [Base, Middle, Tip], pole: false}\n")
    rig = load_rig(rig0.path, spec)
    assert rig.param_names == ["Base.tx", "Base.ty", "Base.tz", "twist", "reach.x", "reach.y", "reach.z"]
    t = torch.linspace(0, 1, 10)[:, None]
    truth = torch.cat([0.2 * torch.sin(3 * t), torch.zeros_like(t), 0.1 * t, 0.5 * t,
                       0.3 + 0.3 * t, -0.5 - 0.3 * t, 0.3 * torch.sin(2 * t)], 1)  # a bent chain
    with torch.no_grad():
        verts = rig.forward(truth).vertices
    res = recover_rig_params(rig, verts, truth[0], progress=False)
    check_ground_truth(rig, truth, verts, res)


@pytest.mark.parametrize("solve", [None, ["Base*", "Middle", "Tip"]])
def test_skinned_vertex_term_equals_the_direct_vertex_error(cyl, solve):
    from torchretarget.recover.energy import SkinnedVertexTerm
    rig, params, verts = cyl
    idx = rig.resolve(solve)
    en = RecoveryEnergy(rig, params[0])
    term = SkinnedVertexTerm(rig, params[0], idx, verts, en.length)
    assert (len(term.moved) > 0) == (solve is None)  # only a solved morph target is skinned explicitly
    p = params[3:6].clone()
    if solve is not None:
        p[:, -1] = params[0, -1]  # held morph weight
    em, joints = term(p, slice(7, 10))
    direct = en.terms(rig.forward(p), p, verts[7:10])["Em"]
    assert torch.allclose(em.float(), direct, rtol=1e-4)
    assert torch.allclose(joints, rig.forward(p).joints)
