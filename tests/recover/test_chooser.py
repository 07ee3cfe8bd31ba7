"""Issue 13: the automatic parameter chooser, the prior towards the first frame, loops that close."""
import math

import pytest
import torch

from torchretarget import recover_rig_params
from torchretarget.core.errors import InputError
from torchretarget.recover.chooser import choose_parameters
from torchretarget.rig import load_rig
from torchretarget.synthetic.rig import rigged_cylinder_glb


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    return load_rig(rigged_cylinder_glb(tmp_path_factory.mktemp("ch") / "c.glb")).to(torch.float64)


def clip(rig, n=16, loop=True):
    """Only Middle.rz (a swing) and Base.tx move; Tip.rx is posed (constant 0.3); the rest is still."""
    p = rig.default_params().double().expand(n, -1).clone()
    names = rig.param_names
    t = torch.arange(n, dtype=torch.float64) / (n - 1 if loop else n)
    p[:, names.index("Middle.rz")] = 0.8 * torch.sin(2 * math.pi * t)
    p[:, names.index("Base.tx")] = 0.05 * torch.sin(2 * math.pi * t)
    p[:, names.index("Tip.rx")] = 0.3
    return p


def test_chooser_solves_what_the_source_moves(rig):
    p = clip(rig)
    c = choose_parameters(rig, rig, p)
    assert sorted(c.solve) == ["Base.tx", "Middle.rz"]
    assert sorted(set(c.solve_first) - set(c.solve)) == ["Tip.rx"]  # placed on the first frame, then held
    assert c.reason["Tip.ry"] == "still" and c.reason["Middle.rz"] == "moving" and c.reason["Tip.rx"] == "posed"
    assert c.source_span["Middle.rz"] == pytest.approx(1.6, abs=0.05)
    # without a source rig (a mesh sequence) everything is solved
    assert choose_parameters(rig).solve == rig.param_names
    w = c.prior_weights(rig.param_names, 0.01, 1.0)
    assert float(w[rig.param_names.index("Tip.ry")]) == 1.0 and float(w[rig.param_names.index("Middle.rz")]) == 0.01
    w0 = c.prior_weights(rig.param_names, 0.01, 1.0, first_frame=True)
    assert float(w0[rig.param_names.index("Tip.rx")]) == 0.01  # free on the first frame


def _noisy_meshes(rig, p, scale=0.004, seed=0):
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        v = rig.forward(p).vertices.double()
    return v + scale * rig.diagonal * torch.randn(v.shape, generator=g, dtype=torch.float64)


def test_soft_hold_and_prior_keep_still_parameters_still(rig):
    # noisy desired meshes: with every parameter free and no prior, the still ones wander to fit noise
    p = clip(rig)
    desired = _noisy_meshes(rig, p)
    free = recover_rig_params(rig, desired, p[0], progress=False)
    c = choose_parameters(rig, rig, p)
    held = recover_rig_params(rig, desired, p[0], prior=c.prior_weights(rig.param_names, 0.01, 100.0),
                              progress=False)
    still = [rig.param_names.index(n) for n, r in c.reason.items() if r == "still" and not n.endswith(("tx", "ty", "tz"))]
    span = lambda x: float((x.max(0).values - x.min(0).values)[still].max())  # noqa: E731
    assert span(held.params) < 0.5 * span(free.params)
    # the moving parameter is still recovered
    k = rig.param_names.index("Middle.rz")
    assert float((held.params[:, k] - p[:, k]).abs().max()) < 0.05
    with pytest.raises(InputError, match="prior"):
        recover_rig_params(rig, desired, p[0], prior=torch.ones(3), progress=False)


def test_periodic_closes_the_loop(rig):
    p = clip(rig)  # first and last frames agree
    desired = _noisy_meshes(rig, p, scale=0.0)
    # the last desired mesh is off (a transfer artefact): a twist the loop does not have
    bad = p[-1].clone()
    bad[rig.param_names.index("Tip.ry")] += 0.4
    with torch.no_grad():
        desired[-1] = rig.forward(bad[None]).vertices[0].double()
    scale = rig.param_scale.double()
    close = lambda r: float(((r.params[-1] - r.params[0]).abs() / scale).max())  # noqa: E731
    src = float(((p[-1] - p[0]).abs() / scale).max())
    open_ = recover_rig_params(rig, desired, p[0], progress=False)
    loop = recover_rig_params(rig, desired, p[0], periodic=True, periodic_weight=10.0, progress=False)
    assert close(open_) > 0.3  # without the option the last frame follows its (off) mesh
    assert close(loop) <= src + 0.05


def test_held_names_are_what_the_prior_holds(rig):
    p = clip(rig)
    p[:, rig.param_names.index("Tip.rz")] = 0.04 * torch.sin(torch.arange(p.shape[0], dtype=torch.float64))
    c = choose_parameters(rig, rig, p)
    assert c.reason["Tip.rz"] == "moving" and c.slow(0.1) == ["Tip.rz"] and c.slow(0.0) == []
    w = c.prior_weights(rig.param_names, 0.01, 1.0, moving=0.03, slow_below=0.1)
    held = c.held_names(0.1)
    assert sorted(held) == sorted(c.held + ["Tip.rz"])
    # exactly the parameters the prior gives the hold's weight
    assert sorted(n for n, x in zip(rig.param_names, w.tolist()) if x == 1.0) == sorted(held)
