"""Distortion metrics: closed forms, a naive per-triangle loop, and ARAP vs the TPS baseline."""
import math

import numpy as np
import pytest
import torch

from torchretarget.mesh2d.triangulate import triangulate_silhouette
from torchretarget.warp.arap import ARAPDeformer
from torchretarget.warp.baseline import tps_baseline
from torchretarget.warp.distortion import (area_distortion, arap_energy, distortion_report, flipped_triangles,
                                           handle_residuals, jacobians, temporal_jitter)


def _tri():
    v = torch.tensor([[0.0, 0.0], [4.0, 0.0], [0.0, 3.0]], dtype=torch.float64)
    return v, torch.tensor([[0, 1, 2]])


def test_rigid_motion_has_zero_distortion():
    v, f = _tri()
    th = 0.8
    R = torch.tensor([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]], dtype=torch.float64)
    moved = (v @ R.T + 5)[None]
    assert torch.allclose(jacobians(moved, v, f)[0, 0], R, atol=1e-12)
    assert arap_energy(moved, v, f).abs().max() < 1e-20
    assert area_distortion(moved, v, f).abs().max() < 1e-12
    assert int(flipped_triangles(moved, v, f)[0]) == 0


def test_uniform_scale_closed_form():
    v, f = _tri()
    s = 1.5
    moved = (v * s)[None]
    # J = s I, nearest rotation I: |J - I|^2 = 2 (s - 1)^2, times the area 6
    assert torch.allclose(arap_energy(moved, v, f), torch.tensor([6 * 2 * (s - 1) ** 2], dtype=torch.float64))
    assert torch.allclose(area_distortion(moved, v, f), torch.tensor([s * s - 1], dtype=torch.float64))
    mirrored = (v * torch.tensor([-1.0, 1.0], dtype=torch.float64))[None]
    assert int(flipped_triangles(mirrored, v, f)[0]) == 1


def test_energy_matches_naive_loop():
    mask = np.zeros((60, 80), dtype=bool)
    mask[10:50, 10:70] = True
    mesh = triangulate_silhouette(mask, max_edge=8.0)
    v, f = mesh.vertices, mesh.faces
    moved = v[None] + torch.randn(3, *v.shape, dtype=torch.float64) * 0.7
    fast = arap_energy(moved, v, f)
    for b in range(3):
        total = 0.0
        for a, bb, c in f.tolist():
            P = torch.stack([v[bb] - v[a], v[c] - v[a]], 1).numpy()
            Q = torch.stack([moved[b, bb] - moved[b, a], moved[b, c] - moved[b, a]], 1).numpy()
            J = Q @ np.linalg.inv(P)
            U, _, Vt = np.linalg.svd(J)
            Rn = U @ Vt
            if np.linalg.det(Rn) < 0:  # nearest *rotation*
                U[:, -1] *= -1
                Rn = U @ Vt
            total += 0.5 * abs(np.linalg.det(P)) * ((J - Rn) ** 2).sum()
        assert fast[b].item() == pytest.approx(total, rel=1e-9)


def test_handle_residuals_and_jitter():
    v, f = _tri()
    verts = torch.stack([v, v + 1, v + 2, v + 4])  # accelerations: 0 then 1 px in x and y
    jit = temporal_jitter(verts)
    assert torch.allclose(jit, torch.tensor([0.0, math.sqrt(2)], dtype=torch.float64))
    r = handle_residuals(verts, torch.tensor([0, 2]), f, verts[:, [0, 2]] + torch.tensor([3.0, 4.0]).double())
    assert torch.allclose(r, torch.full((4, 2), 5.0, dtype=torch.float64))
    rep = distortion_report(verts, v, f, torch.tensor([0, 2]), verts[:, [0, 2]])
    assert rep["handle_residual_max"] == 0.0 and rep["flipped_triangles_max"] == 0
    assert len(rep["arap_energy"]) == 4


def test_arap_less_distorted_than_tps_baseline(shared_data):
    import imageio.v3 as iio
    from torchretarget.io.characters import read_animated_drawing
    from conftest import shared_file
    folder = shared_file("characters", "animated-drawings", "char1")
    mask = iio.imread(folder / "mask.png") > 127
    joints = {n: loc for n, loc in read_animated_drawing(folder).joints.items() if n != "root"}
    names = list(joints)
    pts = torch.tensor(list(joints.values()), dtype=torch.float64)
    mesh = triangulate_silhouette(mask, points=pts)
    h = torch.arange(len(pts))
    arap = ARAPDeformer(mesh.vertices, mesh.faces, h)
    # a waving arm: the elbow and hand swing about the shoulder over 8 frames
    frames = []
    for th in torch.linspace(0, 0.6, 8).tolist():
        q = pts.clone()
        sh = q[names.index("left_shoulder")]
        R = torch.tensor([[math.cos(-th), -math.sin(-th)], [math.sin(-th), math.cos(-th)]], dtype=torch.float64)
        for n in ("left_elbow", "left_hand"):
            q[names.index(n)] = (q[names.index(n)] - sh) @ R.T + sh
        frames.append(q)
    q = torch.stack(frames)
    ours = arap.solve(q)
    base = tps_baseline(mesh.vertices, pts, q)
    e_ours = arap_energy(ours, mesh.vertices, mesh.faces)
    e_base = arap_energy(base, mesh.vertices, mesh.faces)
    assert bool((e_ours[1:] < e_base[1:]).all())
    assert float(e_ours[0]) < 1e-12 and float(e_base[0]) < 1e-8  # frame 0 is the rest pose
    assert int(flipped_triangles(ours, mesh.vertices, mesh.faces).max()) == 0
    assert float(handle_residuals(ours, h, mesh.faces, q).max()) < 1e-8
    assert float(handle_residuals(base, h, mesh.faces, q).max()) < 1e-6  # the TPS interpolates the handles
