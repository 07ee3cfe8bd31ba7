"""Issue 13 item 1: ``recovery.prior_to: motion``: the prior's targets are the first frame's rotations turned by
the source's motion since its frame 0 (composed as rotations), the moving rotations weighted apart."""
import math

import pytest
import torch
from scipy.spatial.transform import Rotation

from torchretarget.recover.chooser import choose_parameters, source_prior_targets
from torchretarget.rig import load_rig
from torchretarget.synthetic.rig import rigged_cylinder_glb


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    return load_rig(rigged_cylinder_glb(tmp_path_factory.mktemp("mp") / "c.glb")).to(torch.float64)


def _source(rig, n=12):
    """Middle swings about a tilted axis by up to 1.2 rad; Tip still."""
    p = rig.default_params().double().expand(n, -1).clone()
    cols = [rig.param_names.index(f"Middle.{a}") for a in ("rx", "ry", "rz")]
    axis = torch.tensor([0.3, 0.2, 0.93], dtype=torch.float64)
    p[:, cols] = (1.2 * torch.sin(torch.linspace(0, math.pi, n, dtype=torch.float64)) + 0.2)[:, None] * axis / axis.norm()
    return p, cols


def test_motion_targets_compose_the_offset_with_the_source_motion(rig):
    src, cols = _source(rig)
    base = rig.default_params().double().clone()
    base[cols] = torch.tensor([0.4, -0.3, 0.1], dtype=torch.float64)        # frame 0 solved elsewhere than the source's
    out = source_prior_targets(rig, rig, src, base, relative=True)
    assert torch.allclose(out[0], base, atol=1e-9)                         # frame 0: the offset itself
    m = Rotation.from_rotvec(src[:, cols].numpy())                         # a naive reference: scipy's composition
    want = (m * m[0].inv() * Rotation.from_rotvec(base[cols].numpy())).as_rotvec()
    got = Rotation.from_rotvec(out[:, cols].numpy())
    assert (got.inv() * Rotation.from_rotvec(want)).magnitude().max() < 1e-9
    # with the source's own frame 0 as the offset, the targets are the source's rotations (prior_to: source)
    same = source_prior_targets(rig, rig, src, src[0], relative=True)
    assert torch.allclose(same[:, cols], source_prior_targets(rig, rig, src, src[0])[:, cols], atol=1e-9)


def test_whole_turns_of_the_source_are_no_motion(rig):
    src, cols = _source(rig)
    turned = src.clone()
    v = turned[5:, cols]
    turned[5:, cols] = v + 2 * math.pi * v / v.norm(dim=-1, keepdim=True)  # the same rotations, a turn further
    base = rig.default_params().double()
    a = source_prior_targets(rig, rig, src, base, relative=True)
    b = source_prior_targets(rig, rig, turned, base, relative=True)
    assert torch.allclose(a, b, atol=1e-9)                                 # composed and unwrapped: continuous
    assert float((a[1:, cols] - a[:-1, cols]).norm(dim=-1).max()) < 0.5


def test_moving_rotations_take_their_own_weight(rig):
    src, cols = _source(rig)
    c = choose_parameters(rig, rig, src)
    names = rig.param_names
    w = c.prior_weights(names, 0.01, 0.1, moving=0.03)
    assert [float(w[k]) for k in cols] == [0.03, 0.03, 0.03]
    assert float(w[names.index("Tip.rx")]) == 0.1                          # still: the soft hold
    assert torch.equal(c.prior_weights(names, 0.01, 0.1), c.prior_weights(names, 0.01, 0.1, moving=0.01))


def test_nearly_still_rotations_are_held_along_the_source_motion(rig):
    src, cols = _source(rig)
    small = rig.default_params().double().expand(src.shape[0], -1).clone()
    tip = [rig.param_names.index(f"Tip.{a}") for a in ("rx", "ry", "rz")]
    small[:, cols] = src[:, cols]
    small[:, tip[0]] = 0.05 * torch.sin(torch.linspace(0, math.pi, src.shape[0], dtype=torch.float64))  # 0.05 rad
    c = choose_parameters(rig, rig, small)
    names = rig.param_names
    assert c.reason["Tip.rx"] == "moving" and c.source_span["Tip.rx"] == pytest.approx(0.05, abs=1e-3)
    w = c.prior_weights(names, 0.01, 0.1, moving=0.03, slow_below=0.1)
    assert float(w[tip[0]]) == 0.1                                         # under slow_below: the hold's weight
    assert [float(w[k]) for k in cols] == [0.03, 0.03, 0.03]              # 1.2 rad: the motion weight
    w = c.prior_weights(names, 0.01, 0.1, moving=0.03, slow_below=0.04)
    assert float(w[tip[0]]) == 0.03
    # the cylinder's three FK triples map one by one to their J.rx/ry/rz parameters (the helper's order)
    from torchretarget.recover.unwrap import rotation_triples
    for row, node in zip(rotation_triples(rig).tolist(), rig._fk_nodes.tolist()):
        joint = rig.skeleton.names[node]
        assert [rig.param_names[k] for k in row if k >= 0] == [f"{joint}.{a}" for a in ("rx", "ry", "rz")
                                                            if f"{joint}.{a}" in rig.param_names]
