"""Issue 13: a fidelity that does not spend the worst vertex (reweighted least squares of the vertex term)."""
import numpy as np
import pytest
import torch

from torchretarget import recover_rig_params
from torchretarget.core.errors import InputError
from torchretarget.recover.energy import REWEIGHT_CAP, QuadraticVertexTerm, SkinnedVertexTerm, reweighted
from torchretarget.rig import load_rig, sample_animation
from torchretarget.synthetic.rig import rigged_cylinder_glb


@pytest.fixture(scope="module")
def cyl(tmp_path_factory):
    path = rigged_cylinder_glb(tmp_path_factory.mktemp("rw") / "c.glb")
    rig = load_rig(path).to(torch.float64)
    params, verts = sample_animation(path, rig=rig)
    return rig, params.double(), verts.double()


def test_reweighted_closed_form():
    e = torch.tensor([[0.5, 1.0, 2.0, 3.0, 1e6]], dtype=torch.float64)
    w = reweighted(e, 1.0)
    # within the threshold: 1; beyond: (e / threshold)^2; capped
    assert torch.allclose(w, torch.tensor([[1.0, 1.0, 4.0, 9.0, REWEIGHT_CAP]], dtype=torch.float64))
    # cumulative over rounds: a vertex still beyond the threshold gains again
    w2 = reweighted(e, 1.0, w)
    assert torch.allclose(w2[0, :4], torch.tensor([1.0, 1.0, 16.0, 81.0], dtype=torch.float64))
    assert float(w2[0, 4]) == REWEIGHT_CAP


def test_weighted_quadratic_term_is_the_weighted_vertex_sum(cyl):
    rig, params, verts = cyl
    gen = torch.Generator().manual_seed(3)
    weights = torch.rand(verts.shape[:2], generator=gen, dtype=torch.float64) * 5
    length = float(rig.diagonal) / 100
    idx = torch.arange(rig.n_params)
    term = SkinnedVertexTerm(rig, params[0], idx, verts, length, weights)
    p = params[1:3] + 0.05 * torch.randn(params[1:3].shape, generator=gen, dtype=torch.float64)
    em, _ = term(p, slice(1, 3))
    # naive: numpy over the skinned vertices
    v = rig.forward(p).vertices.numpy()
    d2 = (((v - verts[1:3].numpy()) / length) ** 2).sum(-1)
    naive = (weights[1:3].numpy() * d2).sum(-1) / rig.n_vertices
    assert np.allclose(em.numpy(), naive, rtol=1e-8, atol=1e-10)
    # unit weights: the thesis's Em
    q1 = QuadraticVertexTerm(rig.lbs_basis(params[0]), verts, length)
    qw = QuadraticVertexTerm(rig.lbs_basis(params[0]), verts, length, weights=torch.ones(verts.shape[:2]))
    m = rig.skin_transforms(p)[0]
    assert torch.allclose(q1(m, slice(1, 3)), qw(m, slice(1, 3)), rtol=1e-9)


def test_reweighting_lowers_the_worst_vertex_of_an_unreachable_mesh(cyl):
    rig, params, verts = cyl
    n = 4
    desired = verts[:n].clone()
    # a bump on a few vertices no pose makes: least squares leaves them far off to fit the rest
    tip = desired[:, :, 1].argmax(1)
    bump = 0.04 * float(rig.diagonal)
    for f in range(1, n):
        near = (verts[f] - verts[f, tip[f]]).norm(dim=-1).argsort()[:6]
        desired[f, near, 0] += bump
    plain = recover_rig_params(rig, desired, params[0])
    rw = recover_rig_params(rig, desired, params[0], reweight=4, reweight_above=0.005)
    worst = lambda r: float(r.relative_error[1:].max())  # noqa: E731
    # measured 3.35 -> 3.09 % of the diagonal; the RMS error rises a little, as the trade says
    assert worst(rw) < 0.95 * worst(plain), (worst(rw), worst(plain))
    assert float(rw.residuals[1:].mean()) < 1.5 * float(plain.residuals[1:].mean())
    # the relative error is recomputed from the returned parameters, not the last round's
    v = rig.forward(rw.params).vertices
    assert torch.allclose((v - desired).norm(dim=-1).max(-1).values / rig.diagonal, rw.relative_error, atol=1e-9)
    # a reachable clip stays where it was: no vertex beyond the threshold, nothing reweighted
    exact = recover_rig_params(rig, verts[:n], params[0])
    again = recover_rig_params(rig, verts[:n], params[0], reweight=2, reweight_above=0.05)
    assert float(again.relative_error.max()) <= float(exact.relative_error.max()) + 1e-6


@pytest.mark.parametrize("kw,word", [({"reweight": -1}, "reweight"), ({"reweight": 1.5}, "reweight"),
                                     ({"reweight_above": 0.0}, "reweight_above"),
                                     ({"reweight_above": float("nan")}, "reweight_above")])
def test_bad_reweight_options_are_refused(cyl, kw, word):
    rig, params, verts = cyl
    with pytest.raises(InputError, match=word):
        recover_rig_params(rig, verts[:2], params[0], **kw)


def test_reweighted_rounds_leave_the_held_parameters_alone(tmp_path):
    """A two-bone chain (the cylinder: Middle swings, Tip's rotations still): bumps at the tip no pose makes.
    The least-squares fit leaves the tip over 3 % of the diagonal; the reweighted rounds with the held
    parameters held exactly bring it under 2.6 %, and those parameters stay at the first solve's values,
    frame by frame (free, they move to chase the bump)."""
    import math

    from torchretarget.recover.chooser import choose_parameters
    rig = load_rig(rigged_cylinder_glb(tmp_path / "c.glb")).to(torch.float64)
    names, n = rig.param_names, 8
    p = rig.default_params().double().expand(n, -1).clone()
    t = torch.arange(n, dtype=torch.float64) / (n - 1)
    p[:, names.index("Middle.rz")] = 0.8 * torch.sin(2 * math.pi * t)
    p[:, names.index("Base.tx")] = 0.05 * torch.sin(2 * math.pi * t)
    p[:, names.index("Tip.rx")] = 0.3
    choice = choose_parameters(rig, rig, p)
    with torch.no_grad():
        v = rig.forward(p).vertices.double()
    desired = v.clone()
    for f in range(1, n):
        near = (v[f] - v[f, v[f, :, 1].argmax()]).norm(dim=-1).argsort()[:6]
        desired[f, near, 0] += 0.04 * rig.diagonal
    kw = dict(prior=choice.prior_weights(names, 0.01, 0.1), reweight_above=0.01)
    plain = recover_rig_params(rig, desired, p[0], **kw)
    held = [x for x in choice.held_names() if "morph" not in x]  # morph weights stay free (documented)
    hold = recover_rig_params(rig, desired, p[0], reweight=4, reweight_hold=held, **kw)
    free = recover_rig_params(rig, desired, p[0], reweight=4, **kw)
    worst = lambda r: float(r.relative_error[1:].max())  # noqa: E731
    # measured: least squares 3.23 %, held 2.37 %, free 2.49 %
    assert worst(plain) > 0.03 and worst(hold) < 0.026
    hi = [names.index(x) for x in held]
    assert torch.equal(hold.params[:, hi], plain.params[:, hi])
    assert float((free.params - plain.params)[:, hi].abs().max()) > 1e-2
    assert torch.equal(hold.solved, plain.solved)  # the result names the clip's solved set, not the rounds'
    with pytest.raises(InputError, match="reweight_hold"):
        recover_rig_params(rig, desired[:3], p[0], solve=["Middle.rz"], reweight=1, reweight_hold=["Middle.*"])


def test_reweight_hold_names_are_checked_by_their_own_name(cyl):
    # a misspelt name is refused as reweight_hold (not as "solve"), with or without rounds; a string is one
    # name or pattern, not its characters
    rig, params, verts = cyl
    for rounds in (0, 1):
        with pytest.raises(InputError, match=r"^reweight_hold: .*Nope"):
            recover_rig_params(rig, verts[:2], params[0], reweight=rounds, reweight_hold=["Nope.rx"])
    one = recover_rig_params(rig, verts[:2], params[0], reweight=1, reweight_hold="Tip.rx")
    two = recover_rig_params(rig, verts[:2], params[0], reweight=1, reweight_hold=["Tip.rx"])
    assert torch.equal(one.params, two.params)
