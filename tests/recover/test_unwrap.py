"""Issue 13: recovered rotation curves without whole turns (the same rotations, continuous in time)."""
import math

import pytest
import torch

from torchretarget.recover.unwrap import rotation_triples, unwrap_rotations
from torchretarget.rig import load_rig
from torchretarget.rig.rotations import axis_angle_to_matrix
from torchretarget.synthetic.rig import rigged_cylinder_glb


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    return load_rig(rigged_cylinder_glb(tmp_path_factory.mktemp("uw") / "c.glb")).to(torch.float64)


def _wrapped(angle, axis):
    """Rotation vectors of ``angle`` about ``axis``, each the shortest equivalent (|v| <= pi): the
    representation jumps by 2 pi where the angle crosses pi."""
    a = torch.remainder(angle + math.pi, 2 * math.pi) - math.pi
    return a[:, None] * axis


def test_unwrap_removes_turns_and_keeps_the_rotations(rig):
    n = 40
    names = rig.param_names
    j = [names.index(f"Middle.r{c}") for c in "xyz"]
    axis = torch.tensor([0.6, 0.0, 0.8], dtype=torch.float64)
    truth = torch.linspace(0.0, 3 * math.pi, n, dtype=torch.float64)  # a steady spin of 1.5 turns
    p = rig.default_params().double().expand(n, -1).clone()
    p[:, j] = _wrapped(truth, axis)
    # Tip: a small sway, but frame 0 given as its 2 pi equivalent (the basin a solver can land in)
    k = [names.index(f"Tip.r{c}") for c in "xyz"]
    sway = 0.2 * torch.sin(torch.linspace(0, 2 * math.pi, n, dtype=torch.float64))
    p[:, k[2]] = sway
    p[0, k[2]] = 0.0 - 2 * math.pi + 1e-3  # same rotation as ~0
    out = unwrap_rotations(rig, p)
    # the spin is continuous: no step over 0.3 rad, and it ends 3 pi along the axis
    steps = (out[1:, j] - out[:-1, j]).norm(dim=-1)
    assert float(steps.max()) < 0.3
    assert torch.allclose(out[:, j] @ axis, truth, atol=1e-9)
    # frame 0 of Tip takes the equivalent near the rest (the reference: None -> zero)
    assert abs(float(out[0, k[2]])) < 1e-2
    assert float(out[:, k[2]].max() - out[:, k[2]].min()) < 0.45
    # the rotations (and so the meshes) are the same
    R0, R1 = axis_angle_to_matrix(p[:, j]), axis_angle_to_matrix(out[:, j])
    assert torch.allclose(R0, R1, atol=1e-9)
    with torch.no_grad():
        assert torch.allclose(rig.forward(p).vertices, rig.forward(out).vertices, atol=1e-9)
    # parameters that are not rotations are untouched
    others = [i for i in range(rig.n_params) if i not in set(rotation_triples(rig).flatten().tolist())]
    assert torch.equal(out[:, others], p[:, others])


def test_unwrap_starts_near_the_reference(rig):
    names = rig.param_names
    i = names.index("Middle.rz")
    p = rig.default_params().double().expand(3, -1).clone()
    p[:, i] = torch.tensor([0.5, 0.6, 0.7], dtype=torch.float64)
    ref = rig.default_params().double().clone()
    ref[i] = 0.5 + 2 * math.pi  # the source's frame 0 sits one turn up: follow it
    out = unwrap_rotations(rig, p, ref)
    assert torch.allclose(out[:, i], p[:, i] + 2 * math.pi, atol=1e-9)
    assert torch.equal(unwrap_rotations(rig, p), p)  # already continuous and short: unchanged
