"""Device and dtype: the torch stages follow their input (issue 14 item 5), checked on CPU machines.

Two stand-ins for a second device: ``meta`` tensors (shape, dtype and device without values) for the
stages that are pure torch (shape context, chi-square costs, the TPS fit and solve, the rig's forward
pass), and float32 against float64 for dtype (the output follows the input). ARAP's solves are
scipy's: the deformer computes on the CPU and returns on the input's device, and refuses a meta input
(it needs values); its ``to()`` moves the tensors it exposes. docs/rigs.md ("Devices") says which
stage runs where.
"""
from __future__ import annotations

import math

import pytest
import torch

from torchretarget.core.errors import InputError
from torchretarget.match.shape_context import chi2_cost, shape_context
from torchretarget.match.shape_match import match_shapes
from torchretarget.rig import load_rig
from torchretarget.synthetic.rig import rigged_cylinder_glb
from torchretarget.warp.arap import ARAPDeformer
from torchretarget.warp.tps import fit_tps, tps_precompute, tps_solve, tps_transform

META = torch.device("meta")


def _ellipses(dtype=torch.float64, n=48):
    """Two (2, n, 2) batches of ellipses, the second turned and stretched (a seeded, closed-form pair)."""
    g = torch.Generator().manual_seed(0)
    t = torch.linspace(0, 2 * math.pi, n + 1, dtype=torch.float64)[:n]
    base = torch.stack([40 * torch.cos(t), 25 * torch.sin(t)], -1)
    src = torch.stack([base, base * 1.1]) + 0.3 * torch.randn(2, n, 2, generator=g, dtype=torch.float64)
    c, s = math.cos(0.2), math.sin(0.2)
    dst = src @ torch.tensor([[c, s], [-s, c]], dtype=torch.float64) * 1.05 + 3.0
    return src.to(dtype), dst.to(dtype)


def _grid(n=5):
    """A square grid mesh: (n*n, 2) vertices 10 px apart, (2 (n-1)^2, 3) faces, four corner handles."""
    ij = torch.stack(torch.meshgrid(torch.arange(n), torch.arange(n), indexing="ij"), -1).reshape(-1, 2)
    verts = ij.double() * 10.0
    faces = []
    for i in range(n - 1):
        for j in range(n - 1):
            a, b, c, d = i * n + j, i * n + j + 1, (i + 1) * n + j, (i + 1) * n + j + 1
            faces += [[a, c, b], [b, c, d]]
    return verts, torch.tensor(faces), torch.tensor([0, n - 1, n * (n - 1), n * n - 1])


# ------------------------------------------------------------------------------------------ meta: shapes

def test_shape_context_and_costs_on_meta():
    src, dst = _ellipses()
    h_cpu = shape_context(src)
    h = shape_context(src.to(META))
    assert h.device == META and h.shape == h_cpu.shape and h.dtype == h_cpu.dtype
    c = chi2_cost(h, shape_context(dst.to(META)))
    assert c.device == META and c.shape == (2, 48, 48)


def test_tps_fit_and_solve_on_meta():
    src, dst = _ellipses()
    tps = fit_tps(src.to(META), dst.to(META), 0.1)
    out = tps_transform(tps, src.to(META))
    assert out.device == META and out.shape == src.shape and out.dtype == src.dtype
    sol = tps_solve(tps_precompute(src.to(META)), dst.to(META), 0.5)
    assert sol.warp_controls().device == META and sol.warp_controls().shape == src.shape


@pytest.fixture(scope="module")
def cylinder(tmp_path_factory):
    return rigged_cylinder_glb(tmp_path_factory.mktemp("rig") / "cylinder.glb")


def test_rig_forward_on_meta(cylinder):
    rig = load_rig(cylinder)
    ref = rig.forward(rig.default_params() + 0.1)
    assert rig.to(META) is rig and rig.device == META  # Module.to semantics: in place, returns the rig
    assert rig.rest_vertices.device == META and rig.skeleton.parents.device == META
    assert rig.faces.device == META and rig._fk_idx.device == META  # index tables move too
    out = rig.forward(torch.zeros(3, rig.n_params, device=META))
    assert out.vertices.device == META and out.vertices.shape == (3, rig.n_vertices, 3)
    assert out.joints.shape == (3,) + tuple(ref.joints.shape[1:])
    # parameters given on another device are moved to the rig's
    assert rig.forward(torch.zeros(rig.n_params)).vertices.device == META


# ------------------------------------------------------------------------------------------ dtype: follows

def test_match_shapes_follows_the_input_dtype():
    src, dst = _ellipses()
    m64 = match_shapes(src, dst, backend="torch")
    m32 = match_shapes(src.float(), dst.float(), backend="torch")
    assert m32.warped.dtype == torch.float32 and m64.warped.dtype == torch.float64
    assert torch.equal(m32.indices, m64.indices)
    assert float((m32.warped.double() - m64.warped).abs().max()) < 1e-3  # pixels


def test_tps_follows_the_input_dtype():
    src, dst = _ellipses()
    out64 = tps_transform(fit_tps(src, dst, 0.1), src)
    out32 = tps_transform(fit_tps(src.float(), dst.float(), 0.1), src.float())
    assert out32.dtype == torch.float32 and out64.dtype == torch.float64
    assert float((out32.double() - out64).abs().max()) < 1e-3
    # a closed form: with no regulariser the spline through the points interpolates them
    assert float((tps_transform(fit_tps(src, dst), src) - dst).abs().max()) < 1e-6


def test_rig_to_casts_in_place_and_forward_follows(cylinder):
    rig = load_rig(cylinder)  # float32 by default
    p = rig.default_params() + 0.2
    v32 = rig.forward(p).vertices
    assert v32.dtype == torch.float32
    assert rig.to(torch.float64) is rig and rig.dtype == torch.float64
    assert rig.skeleton.rest_rotation.dtype == torch.float64 and rig.faces.dtype == torch.int64  # ints stay
    v64 = rig.forward(p.double()).vertices
    assert v64.dtype == torch.float64 and float((v64 - v32.double()).abs().max()) < 1e-4 * rig.diagonal
    assert rig.to("cpu", torch.float32).dtype == torch.float32 and rig.device == torch.device("cpu")
    with pytest.raises(InputError, match="dtype: expected a floating dtype"):
        rig.to(torch.int64)


def test_arap_follows_the_input_dtype_and_computes_on_the_cpu():
    verts, faces, handles = _grid()
    arap = ARAPDeformer(verts, faces, handles)
    q = arap.rest_handles * torch.tensor([1.2, 0.9], dtype=torch.float64)  # a stretch of the corners
    out64 = arap.solve(q)
    out32 = arap.solve(q.float())
    assert out64.dtype == torch.float64 and out32.dtype == torch.float32
    assert float((out32.double() - out64).abs().max()) < 1e-3
    # closed form: the handles are reached (they are vertices here)
    assert float((out64[handles] - q).abs().max()) < 1e-6
    # the deformer's data is on the CPU whatever it was built from; to() moves the exposed tensors
    moved = arap.to(META)
    assert moved is not arap and arap.to("cpu") is arap  # pytorch3d Meshes.to: self when already there
    assert moved.device == META and moved.rest_vertices.device == META and moved.faces.device == META
    assert arap.rest_vertices.device == torch.device("cpu")  # the original is untouched
    assert torch.equal(moved.solve(q), out64)  # the solves still run on the CPU: the input's device
    with pytest.raises(InputError, match="handle_positions: ARAPDeformer solves on the CPU"):
        arap.solve(q.to(META))
