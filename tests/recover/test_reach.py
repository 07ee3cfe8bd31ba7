"""Issue 13 item 2: what the rig can reach (the worst vertex with every parameter free), the bound that says
which part of the recovered-vs-desired error no parameters remove."""
import pytest
import torch

from torchretarget.core.errors import InputError
from torchretarget.recover.reach import rig_reach
from torchretarget.rig import load_rig, sample_animation
from torchretarget.synthetic.rig import rigged_cylinder_glb


@pytest.fixture(scope="module")
def cylinder(tmp_path_factory):
    path = rigged_cylinder_glb(tmp_path_factory.mktemp("reach") / "c.glb")
    rig = load_rig(path).to(torch.float64)
    params, _ = sample_animation(path, rig=rig)
    return rig, params.to(torch.float64)


def test_a_pose_of_the_rig_is_reached_from_another(cylinder):
    rig, params = cylinder
    with torch.no_grad():
        desired = rig.forward(params[5:6]).vertices
    r = rig_reach(rig, desired, params[0])[0]
    assert r["start"] > 1e-2                      # the start is far
    assert r["least_squares"] < 1e-5 and r["minimax_upper"] < 1e-5


def test_a_bump_no_pose_makes_is_bounded_on_both_sides(cylinder):
    rig, params = cylinder
    with torch.no_grad():
        desired = rig.forward(params[5:6]).vertices.clone()
    v = int(desired[0, :, 1].argmax())
    bump = 0.05 * rig.diagonal
    desired[0, v, 0] += bump                      # one vertex off by 5 % of the diagonal: no pose makes it
    r = rig_reach(rig, desired, params[5])[0]
    assert r["start"] == pytest.approx(0.05, rel=1e-6)
    # least squares barely moves for one vertex of many; the worst-vertex fit shares the bump out
    assert r["least_squares"] > 0.04
    assert 0 < r["minimax_lower"] <= r["minimax_upper"] < r["least_squares"]
    assert r["minimax_upper"] <= 0.05             # never worse than the pose itself, the bumped vertex alone off


def test_bad_input_names_the_argument(cylinder):
    rig, params = cylinder
    with pytest.raises(InputError, match="desired"):
        rig_reach(rig, torch.zeros(1, 3, 3), params[0])
    with pytest.raises(InputError, match="power"):
        rig_reach(rig, rig.forward(params[:1]).vertices.detach(), params[0], power=1.0)
    with pytest.raises(InputError, match="solve"):  # none named would free them all, silently
        rig_reach(rig, rig.forward(params[:1]).vertices.detach(), params[0], solve=[])


def test_only_the_free_parameters_move(cylinder):
    rig, params = cylinder
    names = rig.param_names
    target = params[0].clone()
    target[names.index("Middle.rz")] += 0.5
    with torch.no_grad():
        desired = rig.forward(target[None]).vertices
    # the one parameter that differs is free: reached; only others free: the tip stays off
    on = rig_reach(rig, desired, params[0], solve=["Middle.rz"])[0]
    off = rig_reach(rig, desired, params[0], solve=["Base.tx", "Base.ty", "Base.tz"])[0]
    assert on["start"] > 1e-2 and on["least_squares"] < 1e-5
    assert off["least_squares"] > 0.2 * off["start"]
    # no subset reaches further than every parameter free
    assert rig_reach(rig, desired, params[0])[0]["minimax_upper"] <= off["minimax_upper"] + 1e-9
