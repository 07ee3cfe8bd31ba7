"""The flip guard's tools for the search of other flip-free basins (issue 12): the handle path (springs of
growing stiffness, every step flip-free) and the convex relaxation's lower bound on any mesh's energy,
against closed forms and the refinement on a grid."""
import numpy as np
import pytest
import torch

from torchretarget.core import jit
from torchretarget.warp.arap import ARAPDeformer
from torchretarget.warp.distortion import rest_areas
from conftest import grid_mesh


def _boundary(n):
    i = np.arange(n * n)
    r, c = i // n, i % n
    return i[(r == 0) | (c == 0) | (r == n - 1) | (c == n - 1)]


def test_relaxation_bound_closed_forms():
    """Every boundary vertex of a 7 x 7 grid a handle: handles on a uniform stretch ``s p`` (s = 1.5) give the
    relaxed minimum ``s p`` itself (each triangle's J = s I, whose nearest disk matrix is I; the gradient at
    an interior vertex is (s - 1) times the integral of its hat function's gradient, 0), so the bound is
    ``2 (s - 1)^2`` times the area; on ``0.5 p`` it is 0 (the disk holds 0.5 I: compression is free), and 0 on
    a rigid motion. Started from a perturbed mesh, the alternation reaches these values."""
    n = 7
    v, f = grid_mesh(n, 60.0)
    hb = _boundary(n)
    arap = ARAPDeformer(v, f, torch.from_numpy(hb))
    g = arap._guard
    area = float(rest_areas(v, f).sum())
    rng = np.random.default_rng(0)
    th = 0.4
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    targets = [v.numpy() * 1.5, v.numpy() * 0.5 + 7.0, v.numpy() @ rot.T + np.array([3.0, -2.0])]
    X = np.stack(targets)
    inner = np.setdiff1d(np.arange(n * n), hb)
    X[:, inner] += rng.standard_normal((3, inner.size, 2)) * 2.0  # the start; the handles stay on target
    b = g.relaxation_bound(X)
    assert b[0] == pytest.approx(2 * 0.25 * area, rel=1e-6)
    assert abs(b[1]) < 1e-6 * area and abs(b[2]) < 1e-6 * area


def test_relaxation_bound_is_below_every_mesh_with_the_handles():
    """Five handles of a 9 x 9 grid bent and rotated: the bound lies below the energy of the refined solution
    (300 iterations), of its two-step start and of random meshes with the same handles, and above 0."""
    n = 9
    v, f = grid_mesh(n, 80.0)
    hv = np.array([0, n - 1, n * (n - 1), n * n - 1, (n * n) // 2])
    arap = ARAPDeformer(v, f, torch.from_numpy(hv))
    g = arap._guard
    q = v.numpy()[hv].copy()
    q[1] += [10.0, 25.0]
    q[3] += [-20.0, 5.0]
    q[4] += [5.0, -12.0]
    sols = [arap.solve_report(torch.from_numpy(q)[None], iterations=it).vertices.numpy()[0] for it in (300, 0)]
    rng = np.random.default_rng(1)
    rand = sols[0] + rng.standard_normal(sols[0].shape) * 3.0
    rand[hv] = q
    X = np.stack(sols + [rand])
    b = g.relaxation_bound(X)
    e = g.energy(X)
    assert np.allclose(b, b[0], rtol=1e-6)  # the same handles: the same bound from any start
    assert 0 < b[0] < e.min()


@pytest.mark.skipif(not jit.available(), reason="the Newton descent needs numba")
def test_handle_path_reaches_the_handles_flip_free():
    """From the rest mesh of a 9 x 9 grid: handles moved rigidly give the rigid mesh (energy ~0, every vertex
    on the rigid map); handles bent as above give the refinement's converged minimum (one basin here), with
    the handles exactly on their targets and no triangle inverted; both frames together equal each alone."""
    n = 9
    v, f = grid_mesh(n, 80.0)
    hv = np.array([0, n - 1, n * (n - 1), n * n - 1, (n * n) // 2])
    arap = ARAPDeformer(v, f, torch.from_numpy(hv))
    g = arap._guard
    th = 0.5
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    rigid = v.numpy() @ rot.T + np.array([12.0, -4.0])
    bent = v.numpy()[hv].copy()
    bent[1] += [10.0, 25.0]
    bent[3] += [-20.0, 5.0]
    bent[4] += [5.0, -12.0]
    Q = np.stack([rigid[hv], bent])
    R = np.repeat(v.numpy()[None], 2, 0)
    X, ok = g.handle_path(R, Q, hv)
    assert ok.all()
    assert not g.inverted(X).any()
    assert np.array_equal(X[:, hv], Q)
    assert np.abs(X[0] - rigid).max() < 1e-4 and g.energy(X[:1])[0] < 1e-8
    ref = arap.solve_report(torch.from_numpy(bent)[None], iterations=300).vertices.numpy()
    assert g.energy(X[1:])[0] == pytest.approx(g.energy(ref)[0], rel=1e-6)
    assert np.abs(X[1] - ref[0]).max() < 1e-3
    one, _ = g.handle_path(R[1:], Q[1:], hv)
    assert np.allclose(one[0], X[1], atol=1e-9)


@pytest.mark.skipif(not jit.available(), reason="the Newton descent needs numba")
def test_newton_frames_do_not_interact():
    """A frame with a triangle squashed to 1e-7 of its area (its barrier Hessian about 1e14 times the others')
    beside an ordinary one: the ordinary frame's Newton descent (hard handles, and with springs) is the same
    batched as alone. (The Hessian's diagonal shift was once scaled by the largest entry over all frames.)"""
    n = 7
    v, f = grid_mesh(n, 60.0)
    hv = np.array([0, n - 1, n * (n - 1), n * n - 1])
    g = ARAPDeformer(v, f, torch.from_numpy(hv))._guard
    rng = np.random.default_rng(4)
    A = v.numpy().copy()
    a, b, c = f[9].tolist()  # squash triangle 9: its corner a almost onto the edge b-c
    m = 0.5 * (A[b] + A[c])
    A[a] = m + (A[a] - m) * 1e-7
    assert not g.inverted(A[None]).any()
    B = v.numpy() * 1.1 + rng.standard_normal(v.shape) * 0.5
    B[hv] = v.numpy()[hv] * 1.1
    assert not g.inverted(B[None]).any()
    region = np.ones((2, f.shape[0]), dtype=bool)
    both = g.newton(np.stack([A, B]), region, ((1.0, 4),))
    alone = g.newton(B[None], region[:1], ((1.0, 4),))
    assert np.abs(both[1] - alone[0]).max() < 1e-9 and np.abs(both[1] - B).max() > 1e-3
    V = v.shape[0]
    tg = np.concatenate([v.numpy()[hv] * 1.2] * 2)
    both = g.newton(np.stack([A, B]), region, ((1.0, 4),), springs=(np.concatenate([hv, V + hv]), tg, 10.0))
    alone = g.newton(B[None], region[:1], ((1.0, 4),), springs=(hv, tg[hv.size:], 10.0))
    assert np.abs(both[1] - alone[0]).max() < 1e-9 and np.abs(both[1, hv] - B[hv]).max() > 1e-2  # the handles moved


@pytest.mark.skipif(not jit.available(), reason="the Newton descent needs numba")
def test_springs_on_pinned_vertices_are_refused():
    # a spring on a vertex that the region pins (a triangle round it outside the region) cannot move it
    from torchretarget.core.errors import InputError
    v, f = grid_mesh(5, 40.0)
    g = ARAPDeformer(v, f, torch.tensor([0, 24]))._guard
    region = np.ones((1, f.shape[0]), dtype=bool)
    region[0, 0] = False  # the only triangle round vertex 0
    with pytest.raises(InputError, match=r"springs.*\[0\]"):
        g.newton(v.numpy()[None], region, ((1.0, 1),), springs=(np.array([0]), np.zeros((1, 2)), 1.0))
    with pytest.raises(InputError, match="springs"):  # refused also where there is nothing to descend
        g.newton(v.numpy()[None], region, (), springs=(np.array([0]), np.zeros((1, 2)), 1.0))


def test_handle_path_refuses_handles_other_than_the_guards():
    # springs free every guard handle and the final descent pins them all: a subset, an extra vertex or a
    # repeated one would leave handles off their targets while ``ok`` said reached
    from torchretarget.core.errors import InputError
    n = 5
    v, f = grid_mesh(n, 40.0)
    hv = np.array([0, n - 1, n * n - 1])
    g = ARAPDeformer(v, f, torch.from_numpy(hv))._guard
    R = v.numpy()[None]
    for bad in ([0, n - 1], [0, n - 1, n * n - 1, 7], [0, 0, n * n - 1]):
        with pytest.raises(InputError, match="handles"):
            g.handle_path(R, v.numpy()[bad][None], np.array(bad))
    with pytest.raises(InputError, match=r"targets.*\(1, 3, 2\)"):
        g.handle_path(R, v.numpy()[hv], hv)  # no frame axis


def test_relaxation_bound_refuses_no_iterations_and_says_where_it_stopped_early():
    from torchretarget.core.errors import InputError
    n = 7
    v, f = grid_mesh(n, 60.0)
    hb = _boundary(n)
    g = ARAPDeformer(v, f, torch.from_numpy(hb))._guard
    X = (v.numpy() * 1.5)[None]
    for bad in (0, -1, 2.0, True):
        with pytest.raises(InputError, match="iterations"):
            g.relaxation_bound(X, iterations=bad)
    X = X.copy()
    inner = np.setdiff1d(np.arange(n * n), hb)
    X[0, inner] += np.random.default_rng(1).standard_normal((inner.size, 2)) * 2.0
    with pytest.warns(UserWarning, match="relaxation_bound"):
        early = g.relaxation_bound(X, iterations=2)
    assert early[0] > g.relaxation_bound(X)[0]  # stopped early it lies above the minimum: hence the warning
    # every vertex a handle: nothing to minimise, the relaxed energy of the mesh itself (closed form on s p)
    every = ARAPDeformer(v, f, torch.arange(n * n))._guard
    area = float(rest_areas(v, f).sum())
    assert every.relaxation_bound((v.numpy() * 1.5)[None])[0] == pytest.approx(2 * 0.25 * area, rel=1e-9)
