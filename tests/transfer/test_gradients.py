"""Deformation gradients with the fourth vertex, and the sparse operator that maps vertices to them."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from torchretarget.core.errors import InputError
from torchretarget.transfer.gradients import (deformation_gradients, degenerate_faces, face_adjacency,
                                              fourth_vertices, gradient_operator, vertex_components)

TET_V = torch.tensor([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=torch.float64)
TET_F = torch.tensor([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def _rotation(seed):
    q, _ = torch.linalg.qr(torch.randn(3, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(seed)))
    return q * torch.sign(torch.det(q))


def test_one_triangle_fourth_vertex_closed_form():
    v = torch.tensor([[0, 0, 0], [2, 0, 0], [0, 2, 0]], dtype=torch.float64)
    f = torch.tensor([[0, 1, 2]])
    # cross = (0,0,4), |cross| = 4, v4 = v1 + cross / sqrt(4) = (0,0,2)
    np.testing.assert_allclose(fourth_vertices(v, f).numpy(), [[0, 0, 2]])


def test_affine_maps_give_their_linear_part():
    a = torch.tensor([[1.5, 0.2, 0.0], [0.1, 0.8, 0.3], [0.0, -0.4, 1.1]], dtype=torch.float64)
    t = torch.tensor([0.3, -2.0, 5.0], dtype=torch.float64)
    rot = _rotation(1)
    poses = torch.stack([TET_V @ rot.T + t, TET_V + t, TET_V * 3.0])
    q = deformation_gradients(TET_V, poses, TET_F)
    assert q.shape == (3, 4, 3, 3)
    np.testing.assert_allclose(q[0].numpy(), rot.expand(4, 3, 3).numpy(), atol=1e-12)  # rigid: the rotation
    np.testing.assert_allclose(q[1].numpy(), np.tile(np.eye(3), (4, 1, 1)), atol=1e-12)  # translation: identity
    np.testing.assert_allclose(q[2].numpy(), np.tile(3 * np.eye(3), (4, 1, 1)), atol=1e-12)  # uniform scale
    # a general affine map: the in-plane part is exact, the normal direction follows Sumner's v4
    qa = deformation_gradients(TET_V, TET_V @ a.T, TET_F)
    e = (TET_V[TET_F[:, 1]] - TET_V[TET_F[:, 0]])
    np.testing.assert_allclose(torch.einsum("tij,tj->ti", qa, e).numpy(), (e @ a.T).numpy(), atol=1e-12)


def test_operator_matches_gradients_and_naive_loop():
    g = torch.Generator().manual_seed(3)
    ref = TET_V + 0.05 * torch.randn(4, 3, dtype=torch.float64, generator=g)
    pose = ref + 0.2 * torch.randn(4, 3, dtype=torch.float64, generator=g)
    G = gradient_operator(ref, TET_F)
    assert G.shape == (12, 8)
    y_ref = np.concatenate([ref.numpy(), fourth_vertices(ref, TET_F).numpy()])
    np.testing.assert_allclose((G @ y_ref).reshape(4, 3, 3), np.tile(np.eye(3), (4, 1, 1)), atol=1e-12)
    y = np.concatenate([pose.numpy(), fourth_vertices(pose, TET_F).numpy()])
    q = deformation_gradients(ref, pose, TET_F).numpy()
    np.testing.assert_allclose((G @ y).reshape(4, 3, 3), q.transpose(0, 2, 1), atol=1e-12)
    # naive: build each triangle's frames by hand and invert
    for t, (i, j, k) in enumerate(TET_F.tolist()):
        def frame(v, t=t, i=i, j=j, k=k):
            e1, e2 = v[j] - v[i], v[k] - v[i]
            n = np.cross(e1, e2)
            return np.stack([e1, e2, n / np.sqrt(np.linalg.norm(n))], 1)
        np.testing.assert_allclose(q[t], frame(pose.numpy()) @ np.linalg.inv(frame(ref.numpy())), atol=1e-12)


def test_degenerate_faces_are_found_and_refused():
    v = torch.cat([TET_V, torch.tensor([[2.0, 0, 0]], dtype=torch.float64)])
    f = torch.cat([TET_F, torch.tensor([[0, 1, 4], [2, 2, 3]])])  # collinear, repeated vertex
    assert degenerate_faces(v, f).tolist() == [4, 5]
    with pytest.raises(InputError, match="degenerate"):
        deformation_gradients(v, v, f)
    with pytest.raises(InputError, match="faces"):
        gradient_operator(TET_V, TET_F + 1)
    with pytest.raises(InputError, match="deformed"):
        deformation_gradients(TET_V, torch.zeros(2, 5, 3), TET_F)


def test_adjacency_and_components():
    pairs, nonmanifold = face_adjacency(TET_F)
    assert nonmanifold == 0 and pairs.shape == (6, 2)  # every pair of tetrahedron faces shares an edge
    f = torch.cat([TET_F, TET_F + 4])
    n, labels = vertex_components(8, f)
    assert n == 2 and labels[:4].unique().numel() == 1 and labels[0] != labels[4]
    fan = torch.tensor([[0, 1, 2], [0, 1, 3], [0, 1, 4]])  # three triangles on one edge
    pairs, nonmanifold = face_adjacency(fan)
    assert nonmanifold == 1 and pairs.shape[0] == 2


def test_real_horse_gradients_are_near_rotations(shared_data):
    from torchretarget.io.mesh import load_mesh
    d = shared_data / "meshes" / "sumner"
    v, f = load_mesh(d / "horse_ref.obj")
    p, _ = load_mesh(d / "horse-05.obj")
    q = deformation_gradients(v, p, f)
    det = torch.det(q)
    # a pose bends the horse but barely stretches it: most gradients have determinant near 1
    assert float(det.median()) == pytest.approx(1.0, abs=0.05)
    assert float((det > 0).double().mean()) > 0.99
