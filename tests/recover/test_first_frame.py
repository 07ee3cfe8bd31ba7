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


def _spy(monkeypatch):
    seen = []
    real = ff.recover_rig_params

    def spy(*args, **kw):
        seen.append((kw["precondition"], kw["max_iter"], real(*args, **kw)))
        return seen[-1][2]

    monkeypatch.setattr(ff, "recover_rig_params", spy)
    return seen


def test_solve_keeps_the_better_of_both_preconditioners(rig, monkeypatch):
    truth = rig.default_params().clone()
    truth[1] = 0.4
    with torch.no_grad():
        target = rig.forward(truth).vertices[0]
    seen = _spy(monkeypatch)
    res = solve_first_frame(rig, rig.default_params(), target, max_iter=10, precondition="gauss_newton")
    # the diagonal's probe converges within its iterations: no second diagonal solve
    assert [(p, m) for p, m, _ in seen] == [("gauss_newton", ff.FIRST_FRAME_MIN_ITER),
                                            ("diagonal", ff.FIRST_FRAME_PROBE_ITER)]
    assert int(seen[1][2].iterations[1]) < ff.FIRST_FRAME_PROBE_ITER
    errors = [float(r.relative_error[1]) for _, _, r in seen]
    assert float(res.relative_error[1]) == min(errors)
    with torch.no_grad():
        got = rig.forward(res.params[1]).vertices[0]
    assert float((got - target).norm(dim=-1).max()) < 1e-3 * rig.diagonal
    seen.clear()
    solve_first_frame(rig, rig.default_params(), target, precondition="diagonal")
    assert [p for p, _, _ in seen] == ["diagonal"]  # one solve when the run's is the diagonal already


def test_the_diagonal_wins_where_the_whitening_falls_into_another_basin(rig, monkeypatch):
    # a random pose of the cylinder (seeded): the Gauss-Newton whitening taken at the rest pose stops
    # 0.4-5 % off, the diagonal scaling reaches the pose
    g = torch.Generator().manual_seed(0)
    truth = rig.default_params().clone()
    for _ in range(4):
        truth = rig.default_params() + 0.5 * (torch.rand(truth.shape, generator=g, dtype=truth.dtype) - 0.5) * \
            (rig.upper - rig.lower).clamp(max=1.0)
    with torch.no_grad():
        target = rig.forward(truth).vertices[0]
    seen = _spy(monkeypatch)
    res = solve_first_frame(rig, rig.default_params(), target, precondition="gauss_newton")
    gn, diag = (float(r.relative_error[1]) for _, _, r in seen[:2])
    assert gn > 0.003 and diag < 0.001 and seen[1][0] == "diagonal"
    assert float(res.relative_error[1]) == min(float(r.relative_error[1]) for _, _, r in seen)


def test_the_probe_stops_the_diagonal_where_it_is_behind(rig, monkeypatch):
    truth = rig.default_params().clone()
    truth[1] = 0.4
    with torch.no_grad():
        target = rig.forward(truth).vertices[0]
    real = ff.recover_rig_params
    seen = []

    def spy(*args, **kw):  # the run's solve made exact: the diagonal's probe cannot be ahead of it
        r = real(*args, **kw)
        if kw["precondition"] == "gauss_newton":
            r = r._replace(relative_error=torch.zeros_like(r.relative_error))
        seen.append((kw["precondition"], kw["max_iter"]))
        return r

    monkeypatch.setattr(ff, "recover_rig_params", spy)
    res = solve_first_frame(rig, rig.default_params(), target, precondition="gauss_newton")
    assert seen == [("gauss_newton", ff.FIRST_FRAME_MIN_ITER), ("diagonal", ff.FIRST_FRAME_PROBE_ITER)]
    assert float(res.relative_error[1]) == 0.0


def test_settle_solves_frame_zero_from_frame_one_with_the_prior_in_its_order(rig):
    truth = rig.default_params().clone().expand(2, -1).clone()
    truth[0, 1], truth[1, 1] = 0.30, 0.35
    with torch.no_grad():
        desired = rig.forward(truth).vertices
    calls = []

    def targets(base, frames):
        calls.append(list(frames))
        return base.expand(2, -1).clone()

    got = ff.settle_first_frame(rig, rig.default_params(), desired, prior_targets=targets, ws=1e-6)
    assert calls == [[0, 1], [1, 0]]           # frame 1 from frame 0, then frame 0 from frame 1
    with torch.no_grad():
        err = (rig.forward(got).vertices[0] - desired[0]).norm(dim=-1).max()
    assert float(err) < 2e-3 * rig.diagonal
    calls.clear()
    again = ff.settle_first_frame(rig, got, desired, second=truth[1], prior_targets=targets, ws=1e-6)
    assert calls == [[1, 0]]                   # frame 1 given: one solve
    assert abs(float(again[1]) - 0.30) < 0.02


def test_settle_refuses_a_single_frame(rig):
    with torch.no_grad():
        desired = rig.forward(rig.default_params()[None]).vertices
    with pytest.raises(InputError, match="desired"):
        ff.settle_first_frame(rig, rig.default_params(), desired)
