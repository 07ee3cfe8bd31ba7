"""The first-frame rule shared by the rig pipelines: parameters, bounds, the solve."""
import pytest
import torch

from torchretarget.core.errors import InputError
from torchretarget.recover import first_frame_params, solve_first_frame
from torchretarget.recover import first_frame as ff
from torchretarget.rig import load_rig
from torchretarget.synthetic.rig import rigged_cylinder_glb


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    return load_rig(rigged_cylinder_glb(tmp_path_factory.mktemp("cyl") / "cyl.glb", seed=0))


def test_overrides_apply_to_the_start_and_bounds_are_checked(rig):
    start = rig.default_params() + 0.01 * (rig.upper - rig.lower).clamp(max=1.0)
    name = rig.param_names[1]
    p = first_frame_params(rig, {name: 0.1}, start=start)
    expected = start.clone()
    expected[1] = 0.1
    assert torch.equal(p, expected)
    assert torch.equal(first_frame_params(rig), rig.default_params())
    with pytest.raises(InputError, match=f"first_frame.values.{name}"):
        first_frame_params(rig, {name: float(rig.upper[1]) + 1.0}, where="first_frame.values")
    with pytest.raises(InputError, match="no parameter of that name"):
        first_frame_params(rig, {name + "x": 0.1})


def test_solve_forces_the_diagonal_rule_and_reaches_the_pose(rig, monkeypatch):
    torch.manual_seed(0)
    truth = rig.default_params().clone()
    truth[1] = 0.4
    with torch.no_grad():
        target = rig.forward(truth).vertices[0]
    seen = {}
    real = ff.recover_rig_params

    def spy(*args, **kw):
        seen.update(kw)
        return real(*args, **kw)

    monkeypatch.setattr(ff, "recover_rig_params", spy)
    res = solve_first_frame(rig, rig.default_params(), target, max_iter=10, precondition="gauss_newton")
    assert seen["precondition"] == "diagonal" and seen["max_iter"] == ff.FIRST_FRAME_MIN_ITER
    with torch.no_grad():
        got = rig.forward(res.params[1]).vertices[0]
    assert float((got - target).norm(dim=-1).max()) < 1e-3 * rig.diagonal
