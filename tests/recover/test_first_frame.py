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


def test_solve_keeps_the_better_of_both_preconditioners(rig, monkeypatch):
    truth = rig.default_params().clone()
    truth[1] = 0.4
    with torch.no_grad():
        target = rig.forward(truth).vertices[0]
    seen = []
    real = ff.recover_rig_params

    def spy(*args, **kw):
        seen.append((kw["precondition"], kw["max_iter"], real(*args, **kw)))
        return seen[-1][2]

    monkeypatch.setattr(ff, "recover_rig_params", spy)
    res = solve_first_frame(rig, rig.default_params(), target, max_iter=10, precondition="gauss_newton")
    assert [(p, m) for p, m, _ in seen] == [("gauss_newton", ff.FIRST_FRAME_MIN_ITER),
                                            ("diagonal", ff.FIRST_FRAME_MIN_ITER)]
    errors = [float(r.relative_error[1]) for _, _, r in seen]
    assert float(res.relative_error[1]) == min(errors)
    with torch.no_grad():
        got = rig.forward(res.params[1]).vertices[0]
    assert float((got - target).norm(dim=-1).max()) < 1e-3 * rig.diagonal
    seen.clear()
    solve_first_frame(rig, rig.default_params(), target, precondition="diagonal")
    assert [p for p, _, _ in seen] == ["diagonal"]  # one solve when the run's is the diagonal already
