"""The rig pipeline's settle of frame 0 after the clip's solve, and the loop join that follows it only with
``recovery.periodic_weight > 0`` (pipelines/rig_retarget.py, recover.recovery.close_rig_loop)."""
import pytest
import torch

import torchretarget.pipelines.rig_retarget as rr
from torchretarget.config.rig_retarget import RetargetRecoveryOptions
from torchretarget.recover.energy import RecoveryEnergy
from torchretarget.rig import load_rig
from torchretarget.synthetic.rig import rigged_cylinder_glb

STOP = 12  # of the Bend cycle's 61 frames at 30 fps: a clip whose last pose is not its first
NUDGE = ("Middle.rz", 0.15)  # frame 0 off by this, as a first-frame solve in another basin leaves it (radians)


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    return load_rig(rigged_cylinder_glb(tmp_path_factory.mktemp("settle") / "c.glb")).to(torch.float64)


def settle_objective(rig, p, desired0, second, kw):
    """What the settle minimises for frame 0, written out: Em + wu Eu + ws Es towards frame 1's
    parameters ``second`` (the bone lengths are second's), plus the prior's pull on the solved
    parameters towards its targets for frame 0."""
    energy = RecoveryEnergy(rig, second)
    with torch.no_grad():
        e = energy.total(rig.forward(p[None]), p[None], desired0[None], wu=kw["wu"], ws=kw["ws"],
                         prev=second[None])
    idx = rig.resolve(kw["solve"])
    at = second if kw["prior_targets"] is None else kw["prior_targets"](second, [1, 0])[1]
    prior = torch.as_tensor(kw["prior"], dtype=p.dtype).expand(rig.n_params)
    return float(e) + float((prior * ((p - at) / rig.param_scale).pow(2))[idx].sum())


def run(rig, monkeypatch, periodic_weight, nudge):
    """The cylinder onto itself, the loop option forced on; frame 0 nudged off after the settle before the
    clip, so that the one after it has work to do. Returns the result and the post-clip settle's call."""
    calls = []
    real = rr._settle_first

    def spy(tgt, first, desired, **kw):
        out = real(tgt, first, desired, **kw)
        calls.append({"first": first.clone(), "desired0": desired[0].clone(), "out": out.clone(), **kw})
        if kw.get("second") is None:
            out = out.clone()
            out[tgt.param_names.index(NUDGE[0])] += nudge
        return out

    monkeypatch.setattr(rr, "_settle_first", spy)
    res = rr.retarget_rig(rig, rig, None, None, stop=STOP, solve_first_frame=True, progress=False,
                          recovery=RetargetRecoveryOptions(periodic=True, periodic_weight=periodic_weight))
    assert [c.get("second") is not None for c in calls] == [False, True]  # before the clip, after it
    return res, calls[1]


def gap(rig, params):
    return float(((params[-1] - params[0]).abs() / rig.param_scale).max())


def max_error(rig, vertices, desired):
    return float((vertices - desired).norm(dim=-1).max() / rig.diagonal)


@pytest.mark.parametrize("periodic_weight", [0.0, 1.0])
@pytest.mark.parametrize("nudge", [0.0, NUDGE[1]])
def test_settle_lowers_frame_zero_and_the_loop_joins_only_with_a_weight(rig, monkeypatch, periodic_weight, nudge):
    res, settle = run(rig, monkeypatch, periodic_weight, nudge)
    # frame 0 is what the settle returned, from the clip's own frame 1 (the join leaves frames 0 and 1 as they are)
    assert torch.equal(settle["second"], res.params[1])
    assert torch.allclose(res.params[0], settle["out"], atol=1e-12)
    before = settle_objective(rig, settle["first"], settle["desired0"], settle["second"], settle)
    after = settle_objective(rig, settle["out"], settle["desired0"], settle["second"], settle)
    # never raised by more than the solver's stopping tolerance: LBFGS starts from frame 1's parameters, not
    # from frame 0's, and stops where the energy changes less than that (measured: 0.1400478 -> 0.1400479)
    assert after <= before + settle["tolerance"]
    if nudge:
        assert after < 0.01 * before  # the nudge undone (measured 23.6 -> 0.140, the un-nudged value)
    source = rig.params_from_animation(None, fps=30.0, warn=False)[:STOP].double()
    assert gap(rig, source) > 0.5  # a clip that does not loop (0.88 scale units)
    last = max_error(rig, res.recovered[-1], res.desired[-1])
    if periodic_weight == 0:
        # not joined: the last frame keeps fitting its own mesh (measured 0.6 % of the diagonal), not frame 0's
        # pose (30 %); its parameters as far from frame 0's as the source's (1.08 scale units)
        assert last < 0.02
        assert max_error(rig, res.recovered[0], res.desired[-1]) > 0.2
        assert gap(rig, res.params) > 0.5
    else:
        # joined after the settle moved frame 0: the last frame is frame 0's pose (the rig's bounds are far)
        assert gap(rig, res.params) < 1e-9
        assert last > 0.2
    assert res.metrics["recovery"]["loop"]["recovered_first_last"] == pytest.approx(gap(rig, res.params), abs=1e-9)
