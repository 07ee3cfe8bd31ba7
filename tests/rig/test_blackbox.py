"""The black-box rig adapter: finite differences agree with autograd, batching, bad callables."""
import numpy as np
import pytest
import torch

from torchretarget.core.errors import InputError
from torchretarget.rig import BlackBoxRig, load_rig
from torchretarget.synthetic.rig import rigged_cylinder_glb


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    return load_rig(rigged_cylinder_glb(tmp_path_factory.mktemp("bb") / "c.glb"), dtype=torch.float64)


def wrap(rig, batched):
    """A plain numpy callable around the rig, as a Maya or Blender evaluator would be."""
    def one(p):
        with torch.no_grad():
            out = rig.forward(torch.as_tensor(p))
        return out.vertices[0].numpy(), out.joints[0].numpy()

    def many(p):
        with torch.no_grad():
            out = rig.forward(torch.as_tensor(p))
        return out.vertices.numpy(), out.joints.numpy()

    return BlackBoxRig(many if batched else one, rig.param_names, rig.default_params(), rig.lower, rig.upper,
                       batched=batched, param_scale=rig.param_scale, bone_pairs=rig.bone_pairs,
                       controllers=rig.controllers)


@pytest.mark.parametrize("batched", [False, True])
@pytest.mark.parametrize("scheme", ["central", "forward"])
def test_finite_differences_agree_with_autograd(rig, batched, scheme):
    bb = wrap(rig, batched)
    bb.scheme = scheme
    p = (rig.default_params() + 0.3 * torch.randn(rig.n_params, dtype=torch.float64))[None]
    p[0, -1] = 0.5
    wv = torch.randn(1, rig.n_vertices, 3, dtype=torch.float64)
    wj = torch.randn(1, rig.n_joints, 3, dtype=torch.float64)
    grads = []
    for r in (rig, bb):
        x = p.clone().requires_grad_(True)
        out = r.forward(x)
        ((out.vertices * wv).sum() + (out.joints * wj).sum()).backward()
        grads.append(x.grad)
    tol = 1e-6 if scheme == "central" else 1e-3
    assert torch.allclose(grads[0], grads[1], rtol=tol, atol=tol * grads[0].abs().max())
    out_a, out_b = rig.forward(p), bb.forward(p)
    assert torch.allclose(out_a.vertices, out_b.vertices) and torch.allclose(out_a.joints, out_b.joints)


def test_active_subset_costs_only_its_stencil(rig):
    bb = wrap(rig, batched=True)
    x = rig.default_params()[None].clone().requires_grad_(True)
    bb.evaluations = 0
    out = bb.forward(x, active=torch.tensor([3, 4]))
    out.vertices.pow(2).sum().backward()
    assert bb.evaluations == 1 + 2 * 2  # the value, then a central stencil for two parameters
    assert torch.count_nonzero(x.grad[0, [i for i in range(rig.n_params) if i not in (3, 4)]]) == 0
    assert x.grad[0, 3:5].abs().sum() > 0


def test_bad_callables_and_sizes(rig):
    with pytest.raises(InputError, match="callable"):
        BlackBoxRig(42, ["a"])
    with pytest.raises(InputError, match="default_params: expected 2 values"):
        BlackBoxRig(lambda p: (np.zeros((3, 3)), np.zeros((1, 3))), ["a", "b"], [0.0])
    with pytest.raises(InputError, match=r"fn: expected vertices \(B, V, 3\)"):
        BlackBoxRig(lambda p: (np.zeros((3, 2)), np.zeros((1, 3))), ["a"])
    with pytest.raises(InputError, match="finite"):
        BlackBoxRig(lambda p: (np.full((3, 3), np.nan), np.zeros((1, 3))), ["a"])
    bb = wrap(rig, batched=False)
    with pytest.raises(InputError, match=r"expected shape \(13,\)"):
        bb.forward(torch.zeros(3))
