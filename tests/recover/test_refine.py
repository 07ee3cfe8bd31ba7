"""Keyframe refinement of rig parameters (thesis 3.3): propagation, exact keyframes, alpha, bad input."""
import pytest
import torch

from torchretarget.core.errors import InputError
from torchretarget.recover.energy import RecoveryEnergy
from torchretarget.recover.refine import keyframe_alpha, refine_rig_params, touched_spans
from torchretarget.rig import load_rig, sample_animation
from torchretarget.synthetic.rig import rigged_cylinder_glb

NAME = "Middle.rz"


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    path = rigged_cylinder_glb(tmp_path_factory.mktemp("refine") / "c.glb")
    rig = load_rig(path)
    params, verts = sample_animation(path, rig=rig, fps=10)
    return rig, params[:20].clone(), verts[:20].clone()


def test_alpha_is_the_distance_ratio():
    a = keyframe_alpha(20, [1, 6, 15])
    assert a[0] == 1 and a[1] == 1 and a[6] == 1 and a[15] == 1
    for f in range(2, 6):
        assert a[f] == pytest.approx((6 - f) / 5)
    for f in range(7, 15):
        assert a[f] == pytest.approx((15 - f) / 9)
    assert (a[16:] == 1).all()  # after the last keyframe: forward only
    assert touched_spans(20, [0, 1, 6, 15], [6]) == [(1, 6), (6, 15)]
    assert touched_spans(20, [0, 1, 6, 15], [15]) == [(6, 15), (15, 20)]


def test_edit_propagates_smoothly_between_neighbouring_keyframes(clip):
    rig, params, verts = clip
    i = rig.param_names.index(NAME)
    edit = float(params[6, i]) + 0.3
    res = refine_rig_params(rig, verts, params, {6: {NAME: edit}}, previous_keyframes=[1, 15], progress=False)
    assert res.recomputed == [2, 3, 4, 5, 7, 8, 9, 10, 11, 12, 13, 14]
    assert res.keyframes == [0, 1, 6, 15] and res.edited == [6]
    # the keyframe holds exactly: the edited value, the other parameters of frame 6 as they were
    assert res.params[6, i] == pytest.approx(edit, abs=1e-6)
    others = [j for j in range(rig.n_params) if j != i]
    assert torch.equal(res.params[6, others], params[6, others])
    # frames outside the neighbouring keyframes are bit for bit the input
    for f in [0, 1, 15, 16, 17, 18, 19]:
        assert torch.equal(res.params[f], params[f]), f
    change = res.params[:, i] - params[:, i]
    assert (change[2:15].abs() > 1e-3).all()  # every frame of both spans moved
    # rises towards the keyframe, falls after it: no step, the largest jump is about a linear ramp's
    steps = (change[2:16] - change[1:15]).abs()
    assert steps.max() < 2.0 * 0.3 / 5
    assert (change[2:7].diff() > 0).all() and (change[6:16].diff() < 0).all()
    # the meshes follow the edited parameter: the recovered meshes match the propagated desired ones
    v = rig.forward(res.params).vertices
    err = (v - res.desired).norm(dim=-1).max() / rig.diagonal
    assert err < 0.01


def test_two_keyframes_frames_follow_the_nearer_edit(clip):
    rig, params, verts = clip
    i = rig.param_names.index(NAME)
    edits = {5: {NAME: float(params[5, i]) + 0.3}, 15: {NAME: float(params[15, i]) - 0.3}}
    res = refine_rig_params(rig, verts, params, edits, previous_keyframes=[19], progress=False)
    change = res.params[:, i] - params[:, i]
    assert res.params[5, i] == pytest.approx(float(params[5, i]) + 0.3, abs=1e-6)
    assert res.params[15, i] == pytest.approx(float(params[15, i]) - 0.3, abs=1e-6)
    # between the two edits the change goes from +0.3 to -0.3, following alpha
    assert change[7] > 0.1 and change[13] < -0.1
    assert change[7] > change[10] > change[13]
    alpha = keyframe_alpha(20, [5, 15, 19])
    for f in range(6, 15):
        expected = 0.3 * float(alpha[f]) - 0.3 * (1 - float(alpha[f]))
        assert change[f] == pytest.approx(expected, abs=0.05), f
    assert torch.equal(res.params[19], params[19])
    assert res.recomputed == list(range(1, 5)) + list(range(6, 15)) + list(range(16, 19))


def test_solution_is_a_minimum_of_the_span_energy(clip):
    """The joint solve's result has a lower Eq. 3.12 energy than small perturbations of it."""
    rig, params, verts = clip
    i = rig.param_names.index(NAME)
    res = refine_rig_params(rig, verts, params, {6: {NAME: float(params[6, i]) + 0.3}}, previous_keyframes=[1, 15],
                            propagate=False, progress=False)
    energy = RecoveryEnergy(rig, params[0])
    alpha = keyframe_alpha(20, [0, 1, 6, 15])

    def span_energy(p):
        total = 0.0
        for f in range(2, 6):
            out = rig.forward(p[f:f + 1])
            total += float(energy.total(out, p[f:f + 1], verts[f:f + 1], wu=5000, ws=0.01, prev=p[f - 1:f],
                                        next=p[f + 1:f + 2], alpha=float(alpha[f])))
        return total

    best = span_energy(res.params)
    g = torch.Generator().manual_seed(1)
    for _ in range(5):
        p = res.params.clone()
        p[2:6] += 1e-2 * torch.randn(4, rig.n_params, generator=g, dtype=p.dtype)
        assert span_energy(p) > best
    # without propagation the edit is held, but the desired meshes pull the neighbours back
    assert res.params[6, i] == pytest.approx(float(params[6, i]) + 0.3, abs=1e-6)
    assert torch.equal(res.desired, verts.to(res.desired.dtype))
    assert abs(float(res.params[5, i] - params[5, i])) < 0.02  # ws = 0.01 alone cannot carry the edit


def test_bad_input(clip):
    rig, params, verts = clip
    with pytest.raises(InputError, match="no parameter named 'Midle.rz'.*Middle.rz"):
        refine_rig_params(rig, verts, params, {6: {"Midle.rz": 0.1}}, progress=False)
    with pytest.raises(InputError, match="frame 20 is out of range: the clip has 20 frames"):
        refine_rig_params(rig, verts, params, {20: {NAME: 0.1}}, progress=False)
    with pytest.raises(InputError, match=r"keyframes\[6\].Cylinder.morph.Bulge: value 2 is outside.*\[0, 1\]"):
        refine_rig_params(rig, verts, params, {6: {"Cylinder.morph.Bulge": 2.0}}, progress=False)
    with pytest.raises(InputError, match="params: expected shape"):
        refine_rig_params(rig, verts, params[:5], {1: {NAME: 0.1}}, progress=False)
    with pytest.raises(InputError, match="previous_keyframes: frame 30"):
        refine_rig_params(rig, verts, params, {1: {NAME: 0.1}}, previous_keyframes=[30], progress=False)


def test_mesh_level_propagation_with_e5_e6(clip):
    """Deformation transfer re-run with E5/E6 around an edited keyframe mesh (identity transfer)."""
    from torchretarget.transfer import DeformationTransfer, TransferWeights, identity_correspondence
    from torchretarget.transfer.refine import refine_transfer

    rig, params, verts = clip
    rest = rig.forward(rig.default_params()).vertices[0].double()
    faces = rig.faces
    dt = DeformationTransfer(rest, faces, rest, faces, identity_correspondence(rest, faces), TransferWeights(w5=1.0),
                             warn=False)
    desired = dt.transfer(verts.double(), initial=verts[0].double(), progress=False)
    i = rig.param_names.index(NAME)
    edited = params[6].clone()
    edited[i] += 0.4
    key_mesh = rig.forward(edited).vertices[0]
    res = refine_transfer(dt, verts, desired, {6: key_mesh}, previous_keyframes=[1, 15], progress=False)
    assert res.recomputed == [2, 3, 4, 5, 7, 8, 9, 10, 11, 12, 13, 14] and res.keyframes == [0, 1, 6, 15]
    assert torch.allclose(res.desired[6], key_mesh.double())
    for f in [0, 1, 15, 16, 19]:
        assert torch.equal(res.desired[f], desired[f].double())
    # the edit's own effect: against the same re-solve with frame 6 held at its old mesh (E6 alone moves
    # frames too, since the original transfer had E5 only)
    base = refine_transfer(dt, verts, desired, {6: desired[6]}, previous_keyframes=[1, 15], progress=False)
    moved = (res.desired - base.desired).norm(dim=-1).max(-1).values
    assert (moved[2:6].diff() > 0).all() and (moved[6:15].diff() < 0).all()  # largest next to the keyframe
    assert moved[5] > 0.2 * moved[6] and moved[7] > 0.2 * moved[6]  # E5 forwards, E6 backwards
    assert max(res.sweeps) < 50
