"""The numpy quaternion/TRS helpers (glTF files) equal their torch twins (the rig)."""
import numpy as np
import torch

from torchretarget.core.rotations import (axis_angle_to_matrix, matrix_to_quat, matrix_to_quaternion, quat_to_matrix,
                                          quaternion_to_matrix, trs_matrix)


def _rotations(n=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    v = torch.randn(n, 3, generator=g, dtype=torch.float64) * 2.0
    v[:4] = torch.tensor([[0.0, 0, 0], [np.pi, 0, 0], [0, np.pi - 1e-9, 0], [0, 0, -np.pi]])  # w = 0 edges
    return axis_angle_to_matrix(v)


def test_quaternion_to_matrix_numpy_equals_torch():
    q = torch.randn(50, 4, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    q = q / q.norm(dim=-1, keepdim=True)
    np.testing.assert_allclose(quat_to_matrix(q.numpy()), quaternion_to_matrix(q).numpy(), atol=1e-12)
    np.testing.assert_allclose(quat_to_matrix(3.0 * q.numpy()), quat_to_matrix(q.numpy()), atol=1e-12)  # normalised


def test_matrix_to_quaternion_numpy_equals_torch_up_to_sign():
    r = _rotations()
    qn = matrix_to_quat(r.numpy())
    qt = matrix_to_quaternion(r).numpy()
    sign = np.sign(np.sum(qn * qt, -1, keepdims=True))  # q and -q are one rotation
    np.testing.assert_allclose(qn, sign * qt, atol=1e-9)
    assert (qn[:, 3] >= 0).all()
    np.testing.assert_allclose(quat_to_matrix(qn), r.numpy(), atol=1e-9)  # round trip


def test_trs_matrix_is_translation_rotation_scale():
    r = _rotations(8)
    q = matrix_to_quat(r.numpy())
    t = np.arange(24.0).reshape(8, 3)
    s = np.linspace(0.5, 2.0, 24).reshape(8, 3)
    m = trs_matrix(t, q, s)
    ref = np.zeros((8, 4, 4))
    ref[:, :3, :3] = r.numpy() @ np.stack([np.diag(x) for x in s])
    ref[:, :3, 3], ref[:, 3, 3] = t, 1.0
    np.testing.assert_allclose(m, ref, atol=1e-9)
