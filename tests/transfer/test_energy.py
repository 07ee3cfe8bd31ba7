"""The assembled systems against their energies, written here in torch (float64) as the reference.

Each energy term is written from the paper's definition (deformation gradients ``Q = V V_ref^-1``
with free fourth vertices), independently of the sparse builders: the builders' quadratic forms
must equal it at random points, and its autograd gradient must vanish at what the solvers return.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import torch

from torchretarget.transfer import DeformationTransfer, TransferWeights, identity_correspondence
from torchretarget.transfer.correspondence import (closest_term, deform_rounds, identity_term, smoothness_term)
from torchretarget.transfer.deformation_transfer import correspondence_term, deformation_transfer, temporal_term
from torchretarget.transfer.gradients import face_adjacency, fourth_vertices, gradient_operator

from test_deformation_transfer import bend, tube


def gradients_t(x: torch.Tensor, v4: torch.Tensor, faces: torch.Tensor, ref_inv: torch.Tensor) -> torch.Tensor:
    """``(T, 3, 3)`` ``Q = [x1 - x0, x2 - x0, v4 - x0] V_ref^-1`` (edges as columns)."""
    x0 = x[faces[:, 0]]
    frame = torch.stack([x[faces[:, 1]] - x0, x[faces[:, 2]] - x0, v4 - x0], dim=-1)
    return frame @ ref_inv


def ref_inverse(ref: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    return torch.linalg.inv(gradients_t(ref, fourth_vertices(ref, faces), faces, torch.eye(3, dtype=ref.dtype)))


def normal_frames(x: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Gradients of a mesh whose fourth vertices are the normal-based ones (a measured pose)."""
    return gradients_t(x, fourth_vertices(x, faces), faces, torch.eye(3, dtype=x.dtype))


def quad(k: sp.spmatrix, c, y: np.ndarray) -> float:
    r = k @ y - (0.0 if c is None else c)
    return float((r * r).sum())


def test_correspondence_terms_equal_the_torch_energy_and_the_solve_zeroes_its_gradient():
    v, f = tube(n_ring=8, n_len=6)
    ref = v.double()
    target = bend(v, 0.7) * torch.tensor([1.2, 1.0, 0.9], dtype=torch.float64)
    nv, nt = ref.shape[0], f.shape[0]
    ref_inv = ref_inverse(ref, f)
    adj = face_adjacency(f)[0]
    G = gradient_operator(ref, f)
    ws, wi, anchor = 1.0, 0.001, 1e-8

    def e_s(x, v4):
        q = gradients_t(x, v4, f, ref_inv)
        return ((q[adj[:, 0]] - q[adj[:, 1]]) ** 2).sum()

    def e_i(x, v4):
        return ((gradients_t(x, v4, f, ref_inv) - torch.eye(3, dtype=x.dtype)) ** 2).sum()

    # the builders' quadratic forms are the energies, at random points (float64)
    rng = np.random.default_rng(0)
    rows = np.array([3, 7, 11, 20])
    pts = rng.standard_normal((4, 3))
    k_s = smoothness_term(G, adj.numpy())
    k_i, c_i = identity_term(G)
    k_c, c_c = closest_term(nv + nt, rows, pts)
    for _ in range(3):
        y = rng.standard_normal((nv + nt, 3))
        x, v4 = torch.from_numpy(y[:nv]), torch.from_numpy(y[nv:])
        np.testing.assert_allclose(quad(k_s, None, y), float(e_s(x, v4)), rtol=1e-10)
        np.testing.assert_allclose(quad(k_i, c_i, y), float(e_i(x, v4)), rtol=1e-10)
        np.testing.assert_allclose(quad(k_c, c_c, y), float(((x[rows] - torch.from_numpy(pts)) ** 2).sum()),
                                   rtol=1e-12)

    # the rounds' result is a stationary point of the last round's energy, over the free unknowns
    markers = np.array([0, 5, 17, 30, nv - 1])
    fixed = np.zeros(nv + nt, dtype=bool)
    fixed[markers] = True
    y0 = np.concatenate([ref.numpy(), fourth_vertices(ref, f).numpy()])
    y0[markers] = target[markers].numpy()

    def closest(x):  # nearest target vertex, a stand-in for the normal-checked search
        d = ((x[:, None, :] - target.numpy()[None]) ** 2).sum(-1)
        r = np.arange(nv)[~np.isin(np.arange(nv), markers)]
        return r, target.numpy()[d[r].argmin(1)]

    y, (rows, pts) = deform_rounds(ref.numpy(), y0, f.numpy(), fixed, closest, [0.0, 1.0, 10.0],
                                   smoothness_weight=ws, identity_weight=wi, anchor=anchor)
    assert np.abs(y[markers] - target[markers].numpy()).max() == 0.0  # markers held
    yt = torch.from_numpy(y).requires_grad_(True)
    x, v4 = yt[:nv], yt[nv:]
    energy = ws * e_s(x, v4) + wi * e_i(x, v4) + anchor * ((x - ref) ** 2).sum() + \
        10.0 * ((x[torch.from_numpy(rows)] - torch.from_numpy(pts)) ** 2).sum()
    (grad,) = torch.autograd.grad(energy, yt)
    # scale: the gradient of the same energy at the start
    y0t = torch.from_numpy(y0).requires_grad_(True)
    x0, v40 = y0t[:nv], y0t[nv:]
    e0 = ws * e_s(x0, v40) + wi * e_i(x0, v40) + anchor * ((x0 - ref) ** 2).sum() + \
        10.0 * ((x0[torch.from_numpy(rows)] - torch.from_numpy(pts)) ** 2).sum()
    (g0,) = torch.autograd.grad(e0, y0t)
    free = torch.from_numpy(~fixed)
    assert float(grad[free].abs().max()) < 1e-9 * float(g0[free].abs().max())
    assert float(grad[~free].abs().max()) > 1e-6  # the markers are held: their gradient need not vanish


def _transfer_case():
    v, f = tube(n_ring=8, n_len=6)
    target = v * torch.tensor([1.3, 0.8, 1.1], dtype=torch.float64)  # another reference shape
    corr = identity_correspondence(v, f)
    keep = torch.ones(f.shape[0], dtype=torch.bool)
    keep[12:20] = False  # orphans: E2
    corr.pairs = corr.pairs[keep]
    w = TransferWeights(w1=1.0, w2=0.7, w5=0.4)
    dt = DeformationTransfer(v, f, target, f, corr, w)
    return v, f, target, corr, w, dt


def _transfer_energy(y, v, f, target, corr, w, pose, prev, wt):
    """w1 E1 + w2 E2 + wt E5 of the target unknowns ``y = [vertices; fourth vertices]`` (torch)."""
    nv = target.shape[0]
    x, v4 = y[:nv], y[nv:]
    q = gradients_t(x, v4, f, ref_inverse(target, f))
    s = normal_frames(pose, f) @ torch.linalg.inv(normal_frames(v, f))
    p = normal_frames(prev, f) @ torch.linalg.inv(normal_frames(target, f))
    pairs = corr.pairs
    e1 = ((q[pairs[:, 1]] - s[pairs[:, 0]]) ** 2).sum()
    matched = torch.zeros(f.shape[0], dtype=torch.bool)
    matched[pairs[:, 1]] = True
    e2_pairs = []
    for o in torch.nonzero(~matched).flatten().tolist():  # triangles sharing a vertex with the orphan
        for t in range(f.shape[0]):
            if t != o and len(set(f[o].tolist()) & set(f[t].tolist())):
                e2_pairs.append(tuple(sorted((o, t))))
    e2_pairs = torch.tensor(sorted(set(e2_pairs)))
    e2 = ((q[e2_pairs[:, 0]] - q[e2_pairs[:, 1]]) ** 2).sum()
    e5 = ((q - p) ** 2).sum()
    return w.w1 * e1 + w.w2 * e2 + wt * e5


def test_transfer_system_equals_the_torch_energy_and_the_solve_zeroes_its_gradient():
    v, f, target, corr, w, dt = _transfer_case()
    assert dt.stats["orphans"] == 8 and dt.stats["target_components"] == 1
    pose, prev = bend(v, 0.8), bend(target, 0.5)
    inputs, wt = dt.frame_inputs(dt.source_gradients(pose)[0], prev.numpy())
    assert wt == w.w5
    # the assembled quadratic form over all unknowns, y^T A y - 2 b^T y, against the torch energy
    A = (dt._A_static + wt * dt._A5).tocsr()
    b = dt._B @ inputs + dt._b4
    rng = np.random.default_rng(1)
    ys = [rng.standard_normal((dt._n, 3)) for _ in range(3)]
    qf = [float((y * (A @ y)).sum() - 2 * (y * b).sum()) for y in ys]
    en = [float(_transfer_energy(torch.from_numpy(y), v, f, target, corr, w, pose, prev, wt)) for y in ys]
    for k in (1, 2):  # equal up to the constant: compare differences
        np.testing.assert_allclose(qf[k] - qf[0], en[k] - en[0], rtol=1e-9)

    # the production path (Schur elimination, back-substitution, translation) solves it:
    got = dt.solve_frame(pose, previous=prev).double()
    # its fourth vertices are eliminated: the energy is quadratic in them, minimise exactly in torch
    nv = target.shape[0]
    v4 = fourth_vertices(got, f).clone()

    def energy_of(v4_):
        return _transfer_energy(torch.cat([got, v4_]), v, f, target, corr, w, pose, prev, wt)
    g = torch.autograd.functional.jacobian(energy_of, v4).reshape(-1)
    h = torch.autograd.functional.hessian(energy_of, v4).reshape(g.numel(), g.numel())
    v4 = v4 - torch.linalg.solve(h, g).reshape(-1, 3)
    y = torch.cat([got, v4]).requires_grad_(True)
    (grad,) = torch.autograd.grad(_transfer_energy(y, v, f, target, corr, w, pose, prev, wt), y)
    y_rest = torch.cat([target, fourth_vertices(target, f)]).requires_grad_(True)
    (g_rest,) = torch.autograd.grad(_transfer_energy(y_rest, v, f, target, corr, w, pose, prev, wt), y_rest)
    assert float(grad[:nv].abs().max()) < 1e-8 * float(g_rest[:nv].abs().max())


def test_transfer_builders_are_the_terms():
    v, f, target, corr, w, dt = _transfer_case()
    G = gradient_operator(target, f)
    pairs = corr.pairs.numpy()
    k1, p1 = correspondence_term(G, pairs[:, 1], pairs[:, 0], f.shape[0])
    k5 = temporal_term(G)
    rng = np.random.default_rng(2)
    y = rng.standard_normal((G.shape[1], 3))
    s = rng.standard_normal((3 * f.shape[0], 3))
    yt, st = torch.from_numpy(y), torch.from_numpy(s).reshape(-1, 3, 3)
    q = gradients_t(yt[:target.shape[0]], yt[target.shape[0]:], f, ref_inverse(target, f))
    qt = q.transpose(1, 2)  # the builders stack Q^T
    np.testing.assert_allclose(quad(k1, p1 @ s, y), float(((qt[pairs[:, 1]] - st[pairs[:, 0]]) ** 2).sum()),
                               rtol=1e-10)
    np.testing.assert_allclose(quad(k5, s, y), float(((qt - st) ** 2).sum()), rtol=1e-10)


def test_output_dtype_follows_the_input():
    v, f = tube(n_ring=8, n_len=6)
    corr = identity_correspondence(v, f)
    clip = torch.stack([bend(v, 0.3), bend(v, 0.6)])
    for dtype in (torch.float32, torch.float64):
        out = deformation_transfer(v.to(dtype), clip.to(dtype), f, v.to(dtype), f, correspondence=corr,
                                   progress=False)
        assert out.dtype == dtype
    out64 = deformation_transfer(v, clip, f, v, f, correspondence=corr, progress=False)
    assert float((out64 - clip).abs().max()) < 1e-9  # float64 all the way: no float32 rounding
