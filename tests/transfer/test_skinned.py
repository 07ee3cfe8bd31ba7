"""Issue 13: desired meshes from the source's joint rotations blended by the target's skin weights."""
import math

import pytest
import torch

from torchretarget.rig import load_rig
from torchretarget.rig.rotations import axis_angle_to_matrix
from torchretarget.synthetic.rig import rigged_cylinder_glb
from torchretarget.transfer.skinned import SkinnedTransfer, skin_gradients


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    return load_rig(rigged_cylinder_glb(tmp_path_factory.mktemp("sk") / "c.glb")).to(torch.float64)


def _clip(rig, n=3):
    p = rig.default_params().double().expand(n, -1).clone()
    p[:, rig.param_names.index("Middle.rz")] = torch.linspace(0.0, 0.9, n, dtype=torch.float64)
    return p


def test_skin_gradients_closed_form(rig):
    p = _clip(rig)
    g = skin_gradients(rig, p, rig, polar=False)
    assert g.shape == (3, rig.faces.shape[0], 3, 3)
    # frame 0 is the rest: every gradient the identity
    assert torch.allclose(g[0], torch.eye(3, dtype=torch.float64).expand_as(g[0]), atol=1e-9)
    # a triangle skinned to one joint alone gets that joint's rotation; a mixed one the weighted mean
    w = rig._weights.double()[rig.faces].mean(1)
    with torch.no_grad():
        a = rig.skin_transforms(p)[0][..., :3] @ torch.linalg.inv(rig.skin_transforms(p[:1])[0][..., :3])
    ref = torch.einsum("tg,fgij->ftij", w, a)  # naive: per triangle, the weighted sum of the joints' matrices
    assert torch.allclose(g, ref, atol=1e-9)
    pure = (w.max(1).values > 1 - 1e-9).nonzero()[:, 0]
    assert len(pure) > 0
    t = int(pure[-1])
    assert torch.allclose(g[-1, t], a[-1, int(w[t].argmax())], atol=1e-9)
    # polar: each blend's rotation part (orthonormal, det 1, the closest rotation to the blend)
    r = skin_gradients(rig, p, rig)
    eye = torch.eye(3, dtype=torch.float64)
    assert torch.allclose(r @ r.transpose(-1, -2), eye.expand_as(r), atol=1e-9)
    assert torch.allclose(torch.det(r), torch.ones(r.shape[:2], dtype=torch.float64), atol=1e-9)
    u, _, vt = torch.linalg.svd(g[-1])
    assert torch.allclose(r[-1], u @ vt, atol=1e-9)


def test_skinned_transfer_reproduces_a_rig_onto_itself(rig):
    p = _clip(rig)
    with torch.no_grad():
        posed = rig.forward(p).vertices.double()
        rest = rig.forward(rig.default_params()).vertices[0].double()
    out = SkinnedTransfer(rest, rig.faces).solve(skin_gradients(rig, p, rig), posed)
    diag = float((rest.max(0).values - rest.min(0).values).norm())
    assert float((out[0] - posed[0]).norm(dim=-1).max()) < 1e-6 * diag  # the rest onto itself
    err = float((out[-1] - posed[-1]).norm(dim=-1).max()) / diag
    assert err < 0.05, err  # measured 3.3 %: LBS shrinks the bend's inside, the polar blend keeps lengths
    f = rig.faces.long()
    e = torch.cat([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    stretch = lambda x: ((x[e[:, 0]] - x[e[:, 1]]).norm(dim=-1) /  # noqa: E731
                         (rest[e[:, 0]] - rest[e[:, 1]]).norm(dim=-1) - 1).abs()
    assert float(stretch(out[-1]).max()) < float(stretch(posed[-1]).max())
    # the swing is there: the tip moved as much as the rig's own
    tip = posed[-1, :, 1].argmax()
    assert float((out[-1, tip] - rest[tip]).norm()) > 0.5 * float((posed[-1, tip] - rest[tip]).norm())
