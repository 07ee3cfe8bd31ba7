"""The flip guard's pieces (torchretarget/warp/flip_guard.py) against naive references, and its results on
the AnimatedDrawings pig (char6), whose large motion the guard used to leave inverted on 4 frames."""
import numpy as np
import pytest
import torch

from torchretarget.core import jit
from torchretarget.core.errors import RetargetWarning
from torchretarget.warp.arap import ARAPDeformer
from torchretarget.warp.flip_guard import _Patches
from conftest import character_on_harness, grid_mesh


def _grid(n=7, size=60.0):
    return grid_mesh(n, size)


@pytest.fixture
def guard_on_grid():
    """A 7 x 7 grid's deformer (corner and centre handles), its guard and two randomly moved copies (G = 2)."""
    v, f = _grid()
    arap = ARAPDeformer(v, f, torch.tensor([0, 6, 42, 48, 24]))
    rng = np.random.default_rng(0)
    X = v.numpy()[None] + rng.standard_normal((2,) + tuple(v.shape)) * 2.0
    return arap._guard, X, f.numpy()


def test_patch_energy_is_the_energy_of_the_patch_triangles(guard_on_grid):
    """The guard compares energies on the patches only: with the whole mesh as the patch that is the whole
    energy; with a part, moving only its free vertices changes the whole energy by what it changes the part's."""
    g, X, f = guard_on_grid
    T = f.shape[0]
    whole = _Patches(g, np.ones((2, T), dtype=bool))
    assert np.allclose(whole.energy(X.reshape(-1, 2)), g.energy(X), rtol=1e-12)
    region = np.zeros((2, T), dtype=bool)
    region[0, :30], region[1, 20:60] = True, True
    p = _Patches(g, region)
    Y = X.reshape(-1, 2).copy()
    Y[p.free_idx] += np.random.default_rng(1).standard_normal((p.n, 2))
    assert np.allclose(p.energy(Y) - p.energy(X.reshape(-1, 2)), g.energy(Y.reshape(X.shape)) - g.energy(X),
                       rtol=1e-9, atol=1e-9)


def test_banded_factor_solves_the_patch_system(guard_on_grid):
    """The descent's banded Cholesky (RCM order) gives the solution of the patches' system, checked with a
    dense solve of D^T W D assembled here from the patch edges, for two weightings on the same patches."""
    g, X, f = guard_on_grid
    region = np.zeros((2, f.shape[0]), dtype=bool)
    region[0, 10:50], region[1, 30:72] = True, True
    p = _Patches(g, region)
    rng = np.random.default_rng(2)
    b = rng.standard_normal((p.n, 2))
    loc = np.full(2 * g.handle_vertex.size, -1)
    loc[p.free_idx] = np.arange(p.n)
    for stiff in (np.ones(p.gt.size), 1.0 + rng.random(p.gt.size) * 50):
        w = p.weights(stiff)
        K = np.zeros((p.n, p.n))
        for a, c, we in zip(loc[p.ei], loc[p.ej], w):  # edge a -> c: w (x_c - x_a)^2 over the free ends
            for i, si in ((a, -1.0), (c, 1.0)):
                for j, sj in ((a, -1.0), (c, 1.0)):
                    if i >= 0 and j >= 0:
                        K[i, j] += si * sj * we
        assert np.allclose(p.matrix(w).toarray(), K, atol=1e-12)
        assert np.allclose(p.banded_factor(w).solve(b), np.linalg.solve(K, b), atol=1e-9)


def _on_harness(name, motion):
    return character_on_harness(name, motion)


def test_pig_large_motion_is_cleared_and_batched_equals_per_frame(shared_data, monkeypatch):
    """char6 on the large motion: the mirrored handle triangle (torso / front hips, frames 4-16) left 1-5
    inverted triangles on frames 7, 11, 12 and 13 after the doubling rounds; the retry with the gentler
    stiffening clears them. Frames the rounds cleared are not retried (the same meshes as without the
    retry, up to the rounding of a different block-diagonal system), and guarding the frames together equals guarding them one by one."""
    import torchretarget.warp.flip_guard as fg
    mesh, q, arap = _on_harness("char6", "large")
    plain = arap.solve_report(q[4:16], flip_rounds=0)
    X = plain.vertices.numpy()[plain.flipped.numpy() > 0]
    g = arap._guard
    both = g.guard(X.copy(), 10, 12)
    assert not g.inverted(both).any()
    monkeypatch.setattr(fg, "RETRY_ROUND_FACTOR", 0)  # no retry: what the rounds alone leave
    first = g.guard(X.copy(), 10, 12)
    left = g.inverted(first).any(1)
    assert 2 <= left.sum() <= 6
    assert np.allclose(both[~left], first[~left], atol=1e-8)  # (their descent ran beside other frames)
    monkeypatch.undo()
    alone = np.concatenate([g.guard(X[i:i + 1].copy(), 10, 12) for i in range(X.shape[0])])
    assert np.allclose(both, alone, atol=1e-8)
    assert np.allclose(both[:, :q.shape[1]], X[:, :q.shape[1]], atol=1e-12)  # the handles stay put


def _dense_terms(g, x, mu, rhat):
    """The Newton kernel's energy, gradient and Hessian over every vertex of one frame ``x (V, 2)`` (nothing
    pinned), the Hessian dense."""
    from torchretarget.warp.flip_guard import _newton_terms
    T, V = g.faces.shape[0], x.shape[0]
    p = _Patches(g, np.ones((1, T), dtype=bool))
    c0, c1, c2 = p.corners
    dof = (2 * np.repeat(np.stack([c0, c1, c2], 1), 2, axis=1) + np.tile([0, 1], 3)).astype(np.int64)
    hpos = (dof[:, :, None] * 2 * V + dof[:, None, :]).astype(np.int64)
    e, e_arap, gr, h = np.zeros(1), np.zeros(1), np.zeros(2 * V), np.zeros(4 * V * V)
    _newton_terms(x, c0, c1, c2, p.tri, p.gt, g._L6, g._mc, g._ms, g._L6_pinv, g._cross6, p.sign, g.rest_area2,
                  mu, rhat, dof, hpos, e, e_arap, gr, h, True)
    if mu == 0:
        assert e[0] == e_arap[0]
    return e[0], gr, h.reshape(2 * V, 2 * V)


def test_newton_terms_are_the_energy_its_gradient_and_a_psd_hessian(guard_on_grid):
    """The Newton step's per-triangle terms on a 7 x 7 grid: without the barrier the energy is the guard's
    (up to its rest constant); the gradient is the energy's (central differences, barrier on); the Hessian
    is positive semidefinite, and on a stretch (every triangle's |(c, s)| above twice its area, where
    ARAP's Hessian is PSD itself) it is the energy's exact Hessian (central differences of the gradient)."""
    g, X, f = guard_on_grid
    x = X[0]
    e0, _, _ = _dense_terms(g, x, 0.0, 0.25)
    assert np.isclose(e0 + float((g.we * (g.ex ** 2 + g.ey ** 2)).sum()), g.energy(x[None])[0], rtol=1e-10)
    rng = np.random.default_rng(3)
    x = X[0].mean(0) + (X[0] - X[0].mean(0)) * np.array([0.5, 0.6]) + rng.standard_normal(x.shape) * 0.3
    assert not g.inverted(x[None]).any()
    e, grad, H = _dense_terms(g, x, 0.7, 0.5)  # area ratio about 0.3: the barrier is on everywhere
    fd = np.zeros_like(grad)
    h = 1e-6
    for k in range(grad.size):
        xp, xm = x.copy().ravel(), x.copy().ravel()
        xp[k] += h
        xm[k] -= h
        fd[k] = (_dense_terms(g, xp.reshape(x.shape), 0.7, 0.5)[0] - _dense_terms(g, xm.reshape(x.shape), 0.7, 0.5)[0]) / (2 * h)
    assert np.allclose(grad, fd, rtol=1e-5, atol=1e-5 * np.abs(grad).max())
    assert np.linalg.eigvalsh(H).min() > -1e-9 * np.abs(H).max()
    xs = X[0] * 1.6
    _, g0, Hs = _dense_terms(g, xs, 0.0, 0.25)
    fdh = np.zeros_like(Hs)
    for k in range(g0.size):
        xp, xm = xs.copy().ravel(), xs.copy().ravel()
        xp[k] += h
        xm[k] -= h
        fdh[:, k] = (_dense_terms(g, xp.reshape(xs.shape), 0.0, 0.25)[1] - _dense_terms(g, xm.reshape(xs.shape), 0.0, 0.25)[1]) / (2 * h)
    assert np.allclose(Hs, fdh, atol=1e-5 * np.abs(Hs).max())


@pytest.mark.skipif(not jit.available(), reason="the Newton descent needs numba")
def test_newton_descent_lowers_the_pig_energy_flip_free(shared_data, monkeypatch):
    """char6's large motion (frames 4-16, the mirrored handle triangle): after the guard's rounds and its
    reweighted descent, the Newton descent lowers each frame's energy (never raises it; 6 % in all here),
    inverts nothing and leaves the handles and every vertex outside the patches where they were."""
    import torchretarget.warp.flip_guard as fg
    mesh, q, arap = _on_harness("char6", "large")
    plain = arap.solve_report(q[4:16], flip_rounds=0)
    X = plain.vertices.numpy()[plain.flipped.numpy() > 0]
    g = arap._guard
    monkeypatch.setattr(fg, "NEWTON_SCHEDULE", ())
    before = g.guard(X.copy(), 10, 12)
    monkeypatch.undo()
    after = g.guard(X.copy(), 10, 12)
    assert not g.inverted(after).any()
    e0, e1 = g.energy(before), g.energy(after)
    assert (e1 <= e0).all() and e1.sum() < 0.94 * e0.sum()
    moved = (before != after).any(-1)
    assert not moved[:, :q.shape[1]].any()
    assert ((X != before).any(-1) | ~moved).all()  # the Newton descent moves only what the guard's patch moved


def test_newton_without_numba_warns_once_and_returns_the_mesh(guard_on_grid, monkeypatch):
    # where numba cannot load the Newton descent is skipped: the results differ, so the user is told (once)
    import warnings
    import torchretarget.warp.flip_guard as fg
    g, X, _ = guard_on_grid
    region = np.ones((X.shape[0], g.faces.shape[0]), dtype=bool)
    monkeypatch.setattr(fg, "available", lambda: False)
    monkeypatch.setattr(fg, "_NEWTON_WARNED", False)
    with pytest.warns(RetargetWarning, match="numba cannot load"):
        out = g.newton(X.copy(), region)
    assert np.array_equal(out, X)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        g.newton(X.copy(), region)  # no second warning
