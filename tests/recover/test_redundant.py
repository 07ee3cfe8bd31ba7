"""Issue 13: parameters other parameters reproduce exactly (a root above the feet and the body) are found and
held, and a per-frame prior target."""
import pathlib
import types
import warnings

import pytest
import torch

from torchretarget import recover_rig_params
from torchretarget.core.errors import InputError, RetargetWarning
from torchretarget.recover.chooser import redundant_parameters
from torchretarget.rig import load_rig
from torchretarget.rig.rotations import matrix_to_axis_angle
from torchretarget.synthetic.rig import rigged_cylinder_glb

DATA = pathlib.Path(__file__).resolve().parents[2].parent / "shared" / "data" / "rigged"
SIX = ("rx", "ry", "rz", "tx", "ty", "tz")


def _stub(parents, skinning, params):
    """A duck-typed rig: node names ``N0..``, ``skinning`` the nodes that skin vertices."""
    names = [f"N{k}" for k in range(len(parents))]
    return types.SimpleNamespace(
        skeleton=types.SimpleNamespace(names=names, parents=torch.tensor(parents)),
        _weights=torch.ones(4, len(skinning), dtype=torch.float64), _infl_nodes=torch.tensor(skinning),
        param_names=[f"{names[k]}.{c}" for k, cs in params.items() for c in cs])


def test_redundant_rule_closed_form():
    # N0 (root, skins nothing) -> N1 (skins, all six channels), N2 (skins nothing) -> N3 (skins, rotations only)
    rig = _stub([-1, 0, 0, 2], [1, 3], {0: SIX, 1: SIX, 2: SIX, 3: SIX[:3]})
    assert redundant_parameters(rig) == [f"N0.{c}" for c in SIX]  # N2 is not: N3 cannot redo its translation
    # a root that skins vertices itself is never redundant
    assert redundant_parameters(_stub([-1, 0], [0, 1], {0: SIX, 1: SIX})) == []
    # a joint above nothing that skins (a pole target) moves nothing: redundant whatever its channels
    assert redundant_parameters(_stub([-1, 0, 0], [1], {0: ("rx",), 1: SIX, 2: ("rx",)})) == ["N0.rx", "N2.rx"]


def test_cylinder_has_no_redundant_parameter(tmp_path):
    rig = load_rig(rigged_cylinder_glb(tmp_path / "c.glb"))
    assert redundant_parameters(rig) == []  # every joint skins vertices


def _local(rig, p, k):
    """``(4, 4)`` local transform of node ``k`` for parameters ``p (P,)``."""
    rot, tr, _, _ = rig._pose(p[None])
    m = torch.eye(4, dtype=torch.float64)
    m[:3, :3], m[:3, 3] = rot[0, k].double(), tr[0, k].double()
    return m


def test_casual_female_root_is_an_exact_null_space():
    if not (DATA / "QuaterniusCasualFemale.glb").is_file():
        pytest.skip(f"real data folder {DATA} is absent")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RetargetWarning)
        rig = load_rig(DATA / "QuaterniusCasualFemale.glb").to(torch.float64)
    red = redundant_parameters(rig)
    assert {f"Bone.{c}" for c in SIX} <= set(red) and not any(n.startswith(("Body.", "Hips.", "Foot.")) for n in red)
    # any pose of the root is redone by its children's channels: the same mesh with the root at rest
    g = torch.Generator().manual_seed(0)
    names, sk = rig.param_names, rig.skeleton
    p = rig.default_params().double() + 0.2 * torch.randn(rig.n_params, generator=g, dtype=torch.float64)
    p = torch.maximum(torch.minimum(p, rig.upper.double()), rig.lower.double())
    bone = sk.names.index("Bone")
    q = p.clone()
    for c in SIX:
        q[names.index(f"Bone.{c}")] = 0.0
    lift = torch.linalg.solve(_local(rig, q, bone), _local(rig, p, bone))  # rest^-1 posed
    for k, parent in enumerate(sk.parents.tolist()):
        if parent != bone or f"{sk.names[k]}.tx" not in names:
            continue
        m = lift @ _local(rig, p, k)
        rest_r, rest_t = sk.rest_rotation[k].double(), sk.rest_translation[k].double()
        v = matrix_to_axis_angle((rest_r.T @ m[:3, :3])[None])[0]
        for i, c in enumerate(("rx", "ry", "rz")):
            q[names.index(f"{sk.names[k]}.{c}")] = v[i]
        for i, c in enumerate(("tx", "ty", "tz")):
            q[names.index(f"{sk.names[k]}.{c}")] = m[i, 3] - rest_t[i]
    plain = p.clone()
    for c in SIX:
        plain[names.index(f"Bone.{c}")] = 0.0
    with torch.no_grad():
        a, b, c = (rig.forward(x[None]).vertices[0] for x in (p, q, plain))
    assert float((a - c).norm(dim=-1).max() / rig.diagonal) > 0.05  # the root's pose does move the mesh...
    assert float((a - b).norm(dim=-1).max() / rig.diagonal) < 1e-6  # ...and its children redo it (float32 rig data)


def test_per_frame_prior_targets(tmp_path):
    rig = load_rig(rigged_cylinder_glb(tmp_path / "c.glb")).to(torch.float64)
    n = 5
    p = rig.default_params().double().expand(n, -1).clone()
    k = rig.param_names.index("Tip.ry")
    target = p.clone()
    target[:, k] = torch.linspace(0.0, 0.4, n, dtype=torch.float64)
    with torch.no_grad():
        desired = rig.forward(p).vertices.double()
    # a prior far stronger than the meshes: each frame lands on its own row of the targets
    res = recover_rig_params(rig, desired, p[0], prior=1e4, prior_params=target, solve=["Tip.ry"], progress=False)
    assert torch.allclose(res.params[1:, k], target[1:, k], atol=0.02)
    still = recover_rig_params(rig, desired, p[0], prior=1e4, prior_params=p[0], solve=["Tip.ry"], progress=False)
    assert float(still.params[:, k].abs().max()) < 1e-3
    with pytest.raises(InputError, match="prior_params"):
        recover_rig_params(rig, desired, p[0], prior=1.0, prior_params=target[:3], progress=False)
