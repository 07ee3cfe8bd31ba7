"""Igarashi two-step ARAP: closed-form cases, the LBFGS minimum of the same energies, real meshes."""
import math

import numpy as np

import pytest
import torch

from torchretarget.core.errors import InputError
from torchretarget.mesh2d.handles import BarycentricHandles, handle_positions
from torchretarget.mesh2d.triangulate import signed_areas, triangulate_silhouette
from torchretarget.warp.arap import ARAPDeformer, fitted_edges, scale_adjust_energy, scale_free_energy
from conftest import character_on_harness, grid_mesh, shared_file


def _grid_mesh(n=6, size=50.0):
    return grid_mesh(n, size)


def _rot(th):
    return torch.tensor([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]], dtype=torch.float64)


def _rigid(v, th, t):
    return v @ _rot(th).T + torch.tensor(t, dtype=torch.float64)


@pytest.fixture
def grid():
    v, f = _grid_mesh()
    handles = torch.tensor([0, 5, 30, 35, 14])
    return v, f, handles


def test_rigid_motion_moves_mesh_rigidly(grid):
    v, f, h = grid
    arap = ARAPDeformer(v, f, h)
    size = float((v.max(0).values - v.min(0).values).norm())
    for th, t in [(0.7, (13.0, -4.0)), (-2.0, (0.0, 100.0)), (math.pi, (1.0, 1.0))]:
        target = _rigid(v, th, t)
        out, inter = arap.solve(target[h], return_intermediate=True)
        assert (out - target).abs().max() < 1e-5 * size
        assert (inter - target).abs().max() < 1e-5 * size


def test_zero_motion_is_identity_and_batched_matches_single(grid):
    v, f, h = grid
    arap = ARAPDeformer(v, f, h)
    assert torch.allclose(arap.solve(v[h]), v, atol=1e-9)
    q = v[h][None] + torch.randn(4, len(h), 2, dtype=torch.float64) * 5
    batched = arap.solve(q)
    assert batched.shape == (4, v.shape[0], 2)
    for b in range(4):
        assert torch.allclose(batched[b], arap.solve(q[b]), atol=1e-9)
    # handles are hard constraints
    assert torch.allclose(batched[:, h], q, atol=1e-8)
    # a long clip (one solve for all its frames, threads sharing them) and short pieces: the same result
    many = v[h][None] + torch.randn(40, len(h), 2, dtype=torch.float64) * 5
    dense = arap.solve(many)
    sparse = torch.cat([arap.solve(many[i:i + 4]) for i in range(0, 40, 4)])
    size = float((v.max(0).values - v.min(0).values).norm())
    assert (dense - sparse).abs().max() < 1e-10 * size
    assert torch.allclose(dense[:, h], many, atol=1e-8)  # handles exact
    two_step = ARAPDeformer(v, f, h, iterations=0)  # the closed form: float64 on both paths
    assert torch.allclose(two_step.solve(many), torch.cat([two_step.solve(many[i:i + 4]) for i in range(0, 40, 4)]),
                          atol=1e-8)


def test_translation_invariance(grid):
    v, f, h = grid
    arap = ARAPDeformer(v, f, h)
    q = v[h] + torch.randn(len(h), 2, dtype=torch.float64) * 6
    shift = torch.tensor([37.0, -12.5], dtype=torch.float64)
    assert torch.allclose(arap.solve(q + shift), arap.solve(q) + shift, atol=1e-8)
    # and rotating the input rotates the output (the energies are rotation invariant)
    R = _rot(0.9)
    assert torch.allclose(arap.solve(q @ R.T), arap.solve(q) @ R.T, atol=1e-8)


def test_single_triangle():
    v = torch.tensor([[0.0, 0.0], [10.0, 0.0], [3.0, -7.0]], dtype=torch.float64)
    f = torch.tensor([[0, 2, 1]])
    arap = ARAPDeformer(v, f, torch.tensor([0, 1]), iterations=0)  # the two-step closed form
    # moving the two handles apart: step one scales uniformly, step two restores the rest edge lengths
    q = torch.tensor([[0.0, 0.0], [20.0, 0.0]], dtype=torch.float64)
    out, inter = arap.solve(q, return_intermediate=True)
    assert torch.allclose(inter[2], torch.tensor([6.0, -14.0], dtype=torch.float64), atol=1e-9)  # similarity
    # step two by hand: the fitted triangle is the rest one, unrotated; vertex 2 minimises
    # |v2 - v0 - (p2 - p0)|^2 + |v2 - v1 - (p2 - p1)|^2 -> the mean of the two predictions
    expected = 0.5 * ((q[0] + (v[2] - v[0])) + (q[1] + (v[2] - v[1])))
    assert torch.allclose(out[2], expected, atol=1e-9)
    # a rotation of the handles rotates the single triangle rigidly
    R = _rot(1.1)
    out = arap.solve(v[:2] @ R.T)
    assert torch.allclose(out, v @ R.T, atol=1e-9)


def test_one_handle_translates():
    v, f = _grid_mesh(4)
    arap = ARAPDeformer(v, f, torch.tensor([5]))
    out = arap.solve(v[5:6] + torch.tensor([3.0, 4.0], dtype=torch.float64))
    assert torch.allclose(out, v + torch.tensor([3.0, 4.0], dtype=torch.float64), atol=1e-12)


def _lbfgs(fun, x0, iters=400):
    x = x0.clone().requires_grad_(True)
    opt = torch.optim.LBFGS([x], lr=1, max_iter=iters, tolerance_grad=1e-14, tolerance_change=1e-16,
                            history_size=50, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        e = fun(x)
        e.backward()
        return e

    opt.step(closure)
    return x.detach()


@pytest.mark.parametrize("weighted", [False, True])
def test_closed_form_is_lbfgs_minimum(grid, weighted):
    v, f, h = grid
    w = torch.rand(f.shape[0], dtype=torch.float64) * 4 + 0.5 if weighted else None
    arap = ARAPDeformer(v, f, h, weights=w, iterations=0, flip_rounds=0)  # the two-step closed form
    q = v[h] + torch.randn(len(h), 2, dtype=torch.float64) * 8
    out, inter = arap.solve(q, return_intermediate=True)
    free = torch.ones(v.shape[0], dtype=torch.bool)
    free[h] = False

    def assemble(x):
        full = torch.zeros_like(v).index_put((torch.nonzero(free)[:, 0],), x)
        return full.index_put((h,), q)

    # step one: the scale-free energy, handles fixed
    x1 = _lbfgs(lambda x: scale_free_energy(assemble(x), v, f, w), v[free].clone())
    e1_lbfgs = scale_free_energy(assemble(x1), v, f, w)
    e1_closed = scale_free_energy(inter, v, f, w)
    assert e1_closed <= e1_lbfgs * (1 + 1e-8) + 1e-10
    assert torch.allclose(assemble(x1), inter, atol=1e-4)
    # step two: the scale-adjustment energy for the triangles fitted to step one's result
    fe = fitted_edges(inter, v, f)
    x2 = _lbfgs(lambda x: scale_adjust_energy(assemble(x), fe, f, w), v[free].clone())
    e2_closed = scale_adjust_energy(out, fe, f, w)
    assert e2_closed <= scale_adjust_energy(assemble(x2), fe, f, w) * (1 + 1e-8) + 1e-10
    assert torch.allclose(assemble(x2), out, atol=1e-4)
    # and the closed form is a strict minimum: any perturbation of a free vertex raises E2
    bumped = out.clone()
    bumped[free.nonzero()[0, 0]] += 0.1
    assert scale_adjust_energy(bumped, fe, f, w) > e2_closed


def test_fitted_triangle_is_rotated_rest():
    v = torch.tensor([[0.0, 0.0], [4.0, 1.0], [1.0, 5.0]], dtype=torch.float64)
    f = torch.tensor([[0, 1, 2]])
    # a similarity (scale 3, rotation 0.4) plus noise: the fit is the rest triangle rotated by ~0.4
    inter = (3 * v @ _rot(0.4).T)[None]
    fe = fitted_edges(inter, v, f)[0, 0]
    rest_edges = v[[1, 2, 0]] - v
    assert torch.allclose(fe, rest_edges @ _rot(0.4).T, atol=1e-12)


def test_barycentric_handles_hit_targets(grid):
    v, f, _ = grid
    handles = BarycentricHandles(torch.tensor([0, 17, 49, 30]),
                                 torch.tensor([[0.2, 0.3, 0.5], [1 / 3, 1 / 3, 1 / 3], [0.6, 0.2, 0.2],
                                               [0.1, 0.1, 0.8]], dtype=torch.float64))
    arap = ARAPDeformer(v, f, handles)
    rest_q = handle_positions(v, handles, f)
    assert torch.allclose(arap.solve(rest_q), v, atol=1e-8)
    q = _rigid(rest_q, 0.5, (3.0, 2.0))
    assert torch.allclose(arap.solve(q), _rigid(v, 0.5, (3.0, 2.0)), atol=1e-6)
    q = rest_q + torch.randn_like(rest_q) * 3
    assert torch.allclose(handle_positions(arap.solve(q), handles, f), q, atol=1e-8)


@pytest.mark.parametrize("iterations", [0, None])
def test_barycentric_handles_with_first_weight_one_hit_targets(grid, iterations):
    # [1, w, -w] sums to 1 but is not a vertex: it must not take the vertex-handle path
    v, f, _ = grid
    handles = BarycentricHandles(torch.tensor([0, len(f) - 1]),
                                 torch.tensor([[1.0, 0.5, -0.5], [1.0, 0.3, -0.3]], dtype=torch.float64))
    arap = ARAPDeformer(v, f, handles)
    assert arap._vertex_handles is None
    q = handle_positions(v, handles, f).clone()
    q[1] += torch.tensor([2.0, 1.0], dtype=torch.float64)
    kw = {} if iterations is None else {"iterations": iterations}
    out = arap.solve(q, **kw)
    assert torch.allclose(handle_positions(out, handles, f), q, atol=1e-9, rtol=0)


def test_stiffer_region_deforms_less(grid):
    v, f, _ = grid
    h = torch.tensor([0, 5, 30, 35, 16])
    q = v[h].clone()
    q[-1] += torch.tensor([10.0, 6.0], dtype=torch.float64)  # pull a handle on the right side
    cen = v[f].mean(1)
    left = cen[:, 0] < 25
    from torchretarget.warp.distortion import arap_energy
    soft = ARAPDeformer(v, f, h).solve(q)
    w = torch.where(left, 100.0, 1.0).to(torch.float64)
    stiff = ARAPDeformer(v, f, h, weights=w).solve(q)
    e_soft = arap_energy(soft[None], v, f, per_triangle=True)[0]
    e_stiff = arap_energy(stiff[None], v, f, per_triangle=True)[0]
    assert e_stiff[left].sum() < 0.5 * e_soft[left].sum()


def test_bad_input(grid):
    v, f, h = grid
    with pytest.raises(InputError, match="handles"):
        ARAPDeformer(v, f, torch.tensor([0, 99]))
    with pytest.raises(InputError, match="handles"):
        ARAPDeformer(v, f, torch.tensor([1.0, 2.0]))
    with pytest.raises(InputError, match="faces"):
        ARAPDeformer(v, torch.tensor([[0, 1, 2], [0, 1, 100]]), h)
    with pytest.raises(InputError, match="degenerate"):
        ARAPDeformer(torch.tensor([[0.0, 0], [1, 0], [2, 0]]), torch.tensor([[0, 1, 2]]), torch.tensor([0, 1]))
    with pytest.raises(InputError, match="weights"):
        ARAPDeformer(v, f, h, weights=-torch.ones(f.shape[0]))
    arap = ARAPDeformer(v, f, h)
    with pytest.raises(InputError, match="handle_positions"):
        arap.solve(torch.zeros(3, 2))
    with pytest.raises(InputError, match="handle_positions"):
        arap.solve(torch.full((len(h), 2), float("nan")))
    # two disconnected parts with handles on one only: singular
    v2 = torch.cat([v, v + 100])
    f2 = torch.cat([f, f + v.shape[0]])
    with pytest.raises(InputError, match="part of 36 vertices"):
        ARAPDeformer(v2, f2, h)
    assert ARAPDeformer(v2, f2, torch.cat([h, h + v.shape[0]])).solve(v2[torch.cat([h, h + 36])]).shape == (72, 2)


def test_animated_drawings_character_deforms(shared_data):
    import imageio.v3 as iio
    from torchretarget.io.characters import read_animated_drawing
    folder = shared_file("characters", "animated-drawings", "char1")
    mask = iio.imread(folder / "mask.png") > 127
    joints = {n: loc for n, loc in read_animated_drawing(folder).joints.items() if n != "root"}
    pts = torch.tensor(list(joints.values()), dtype=torch.float64)
    mesh = triangulate_silhouette(mask, points=pts)
    h = torch.arange(len(pts))
    arap = ARAPDeformer(mesh.vertices, mesh.faces, h)
    # raise the right hand by rotating the right arm 40 degrees about the shoulder
    names = list(joints)
    q = pts.clone()
    sh = q[names.index("right_shoulder")]
    for n in ("right_elbow", "right_hand"):
        q[names.index(n)] = (q[names.index(n)] - sh) @ _rot(0.7).T + sh
    out = arap.solve(q)
    assert torch.allclose(out[h], q, atol=1e-8)
    assert int((signed_areas(out, mesh.faces) <= 0).sum()) == 0
    size = float((mesh.vertices.max(0).values - mesh.vertices.min(0).values).norm())
    target = _rigid(mesh.vertices, 0.3, (20.0, 5.0))
    assert (arap.solve(target[h]) - target).abs().max() < 1e-5 * size


def _naive_local_global(v, f, h, q, start, iterations, w=None, energy="edges"):
    """Sorkine-Alexa iterations written out: per edge weights (the rigidity, times half the cotangent of
    the opposite angle for "area"), SVD rotations per triangle, dense normal equations per iteration."""
    v, f, start = v.numpy(), f.numpy(), start.numpy().copy()
    T, V = f.shape[0], v.shape[0]
    w = np.ones(T) if w is None else w.numpy()
    free = np.setdiff1d(np.arange(V), h.numpy())
    edges = ((0, 1, 2), (1, 2, 0), (2, 0, 1))  # edge a -> b, opposite corner c

    def weight(t, a, b, c):
        if energy == "edges":
            return w[t]
        p, r = v[f[t, a]] - v[f[t, c]], v[f[t, b]] - v[f[t, c]]
        return w[t] * 0.5 * np.dot(p, r) / abs(p[0] * r[1] - p[1] * r[0])

    x = start
    for _ in range(iterations):
        rows, rhs, ws = [], [], []
        for t in range(T):
            M = np.zeros((2, 2))
            for a, b, c in edges:
                M += weight(t, a, b, c) * np.outer(x[f[t, b]] - x[f[t, a]], v[f[t, b]] - v[f[t, a]])
            U, _, Vt = np.linalg.svd(M)
            R = U @ np.diag([1.0, np.linalg.det(U @ Vt)]) @ Vt  # the nearest proper rotation
            for a, b, c in edges:
                row = np.zeros(V)
                row[f[t, b]], row[f[t, a]] = 1.0, -1.0
                rows.append(row)
                rhs.append(R @ (v[f[t, b]] - v[f[t, a]]))
                ws.append(weight(t, a, b, c))
        A, B, W = np.array(rows), np.array(rhs), np.diag(ws)
        B = B - A[:, h.numpy()] @ q.numpy()
        Af = A[:, free]
        x = x.copy()
        x[free] = np.linalg.solve(Af.T @ W @ Af, Af.T @ W @ B)
        x[h.numpy()] = q.numpy()
    return torch.from_numpy(x)


def test_two_step_only_does_not_build_the_area_system(grid):
    # iterations=0 never refines: the area-weighted system must not be factored (it was, racing threads)
    v, f, h = grid
    torch.manual_seed(3)
    q = v[h][None] + torch.randn(64, len(h), 2, dtype=torch.float64) * 5  # enough frames for the threads
    area = ARAPDeformer(v, f, h, energy="area", iterations=0, flip_rounds=0)
    sol = area.solve_report(q)
    assert area._refine_cache is None and area._order_cache is None
    # unchanged: the edges deformer's two-step result, and the refinement's own starting energy
    edges = ARAPDeformer(v, f, h, iterations=0, flip_rounds=0)
    assert torch.allclose(sol.vertices, edges.solve(q), atol=1e-12, rtol=0)
    refined = ARAPDeformer(v, f, h, energy="area", flip_rounds=0).solve_report(q, iterations=1)
    assert sol.energy.shape == (1, 64)
    assert torch.allclose(sol.energy[0], refined.energy[0], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("energy", ["edges", "area"])
@pytest.mark.parametrize("weighted", [False, True])
def test_refinement_matches_naive_local_global_and_lowers_energy(grid, weighted, energy):
    v, f, h = grid
    v = v + torch.randn(v.shape, dtype=torch.float64) * 1.5  # uneven triangles: the cotangents differ
    w = torch.rand(f.shape[0], dtype=torch.float64) * 4 + 0.5 if weighted else None
    arap = ARAPDeformer(v, f, h, weights=w, flip_rounds=0, acceleration="none", energy=energy)
    q = v[h] + torch.randn(len(h), 2, dtype=torch.float64) * 8
    two_step = arap.solve(q, iterations=0)
    for it in (1, 4):
        ref = _naive_local_global(v, f, h, q, two_step, it, w, energy)
        assert torch.allclose(arap.solve(q, iterations=it), ref, atol=1e-8)
    qq = torch.stack([q, v[h] + torch.randn(len(h), 2, dtype=torch.float64) * 8])
    sol = arap.solve_report(qq, iterations=30)
    e = sol.energy  # (31, 2): non-increasing in every frame
    assert e.shape == (31, 2)
    assert bool((e[1:] <= e[:-1] * (1 + 1e-12) + 1e-12).all())
    assert bool((e[-1] < e[0]).all())
    # Anderson acceleration (the default): still monotone, handles exact, and lower after as many iterations
    acc = arap.solve_report(qq, iterations=30, acceleration="anderson")
    ea = acc.energy
    assert bool((ea[1:] <= ea[:-1] * (1 + 1e-12) + 1e-12).all())
    assert bool((ea[-1] <= e[-1] * (1 + 1e-9)).all())
    assert torch.allclose(acc.vertices[:, h], qq, atol=1e-8)
    from torchretarget.warp.distortion import arap_energy
    if not weighted:  # the measured distortion (area x |J - R|^2) falls too, here
        closed = arap.solve(sol.vertices[:, h], iterations=0)
        assert float(arap_energy(sol.vertices, v, f).sum()) < float(arap_energy(closed, v, f).sum())
    if energy == "area":  # the refinement's energy is the measured distortion, rigidity-weighted
        per = arap_energy(sol.vertices, v, f, per_triangle=True) * (torch.ones(f.shape[0], dtype=torch.float64) if w is None else w)[None]
        assert torch.allclose(sol.energy[-1], per.sum(-1), rtol=1e-9)
    # a clip solved at once (in chunks of 64 frames) or in pieces: the same refinement (frames are independent)
    many = v[h][None] + torch.randn(70, len(h), 2, dtype=torch.float64) * 5
    whole = arap.solve(many, iterations=3)
    pieces = torch.cat([arap.solve(many[i:i + 7], iterations=3) for i in range(0, 70, 7)])
    size = float((v.max(0).values - v.min(0).values).norm())
    assert (whole - pieces).abs().max() < 1e-10 * size


def test_handle_system_eliminated_and_corrected_agree_with_kkt(grid):
    # the global step's constrained least squares: vertex handles eliminated, or the handles' correction of
    # A + C^T C (barycentric handles' path), against the dense KKT system solved in numpy
    import scipy.sparse as sp
    from torchretarget.mesh2d.handles import constraint_matrix
    from torchretarget.warp.arap import _HandleSystem, edge_operator
    v, f, h = grid
    gen = np.random.default_rng(5)
    V, K = v.shape[0], len(h)
    D = edge_operator(f, gen.uniform(0.5, 4.0, f.shape[0]), V)
    A = (D.T @ D).tocsr()
    C = constraint_matrix(h, f, V)
    rhs, qk = gen.standard_normal((V, 6)), gen.standard_normal((K, 6)) * 10
    kkt = np.block([[A.toarray(), C.T.toarray()], [C.toarray(), np.zeros((K, K))]])
    ref = np.linalg.solve(kkt, np.concatenate([rhs, qk]))[:V]
    for vertices in (h.numpy(), None):
        x = _HandleSystem(A, C, vertices, "test").solve(rhs, qk)
        assert np.abs(x - ref).max() < 1e-9 * np.abs(ref).max()
        assert np.abs(C @ x - qk).max() < 1e-9 * np.abs(qk).max()


def test_run_parts_runs_each_range_once_with_serial_kernels():
    # one range of frames per thread, and every kernel inside a range on its own thread (no nested hand-off)
    from torchretarget.warp import _arap_kernels
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    seen = []
    try:
        _arap_kernels.run_parts(lambda b0, b1: seen.append((b0, b1, _arap_kernels.split_count(64))), 40)
        after = _arap_kernels.split_count(64)
    finally:
        torch.set_num_threads(before)
    assert sorted(seen) == [(0, 20, 1), (20, 40, 1)] and after == 2


def test_run_parts_waits_for_the_workers_when_the_callers_range_raises():
    # the caller's range fails while a worker's is still running: the error must wait for the worker
    import time
    from torchretarget.warp import _arap_kernels
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    finished = []

    def part(b0, b1):
        if b0 == 0:
            raise RuntimeError("caller's range failed")
        time.sleep(0.3)
        finished.append((b0, b1))

    try:
        with pytest.raises(RuntimeError, match="caller's range failed"):
            _arap_kernels.run_parts(part, 40)
        assert finished == [(20, 40)]  # the worker ended before the error reached here
    finally:
        torch.set_num_threads(before)


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("acceleration", ["none", "anderson"])
def test_compiled_refinement_equals_the_numpy_path(grid, monkeypatch, acceleration, threads):
    # the numba kernels (local step + right-hand side in one pass, Anderson's dots and extrapolation; 20
    # frames: with 2 threads each thread refines 10 of them) against the scipy sparse products and einsums
    # used where numba cannot load
    from torchretarget.warp import _arap_kernels
    if not _arap_kernels.available():
        pytest.skip("numba is not importable: only the numpy path exists")
    v, f, h = grid
    gen = torch.Generator().manual_seed(3)
    v = v + torch.randn(v.shape, dtype=torch.float64, generator=gen) * 1.5
    w = torch.rand(f.shape[0], dtype=torch.float64, generator=gen) * 4 + 0.5
    q = v[h][None] + torch.randn(20, len(h), 2, dtype=torch.float64, generator=gen) * 8
    arap = ARAPDeformer(v, f, h, weights=w, flip_rounds=0, acceleration=acceleration)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        assert _arap_kernels.split_count(20) == threads
        fast = arap.solve_report(q, iterations=12)
        # inverted-triangle counts: the rest mesh (none), mirrored (all), one vertex pushed across its neighbours
        X = v.numpy()[:, None, :].repeat(20, 1)  # (V, B, 2)
        X[:, 1, 0] *= -1
        X[14, 2] = v[21].numpy() + 3.0
        X = np.concatenate([X[..., 0], X[..., 1]], 1)
        counts = arap._flips(X)
    finally:
        torch.set_num_threads(before)
    assert counts[0] == 0 and counts[1] == f.shape[0] and 0 < counts[2] < f.shape[0]
    monkeypatch.setattr(_arap_kernels, "available", lambda: False)
    slow = arap.solve_report(q, iterations=12)
    assert np.array_equal(counts, arap._flips(X))
    assert torch.equal(fast.flipped, slow.flipped)
    assert torch.allclose(fast.vertices, slow.vertices, atol=1e-9)
    assert torch.allclose(fast.energy, slow.energy, rtol=1e-9)
    assert bool((fast.energy[-1] < fast.energy[0]).all())


def test_refinement_keeps_rigid_identity_and_single_triangle_exact(grid):
    v, f, h = grid
    arap = ARAPDeformer(v, f, h, iterations=25)
    assert torch.allclose(arap.solve(v[h]), v, atol=1e-9)
    target = _rigid(v, 1.3, (7.0, -20.0))
    assert torch.allclose(arap.solve(target[h]), target, atol=1e-8)
    tri = torch.tensor([[0.0, 0.0], [10.0, 0.0], [3.0, -7.0]], dtype=torch.float64)
    one = ARAPDeformer(tri, torch.tensor([[0, 2, 1]]), torch.tensor([0, 1]), iterations=25)
    R = _rot(-2.2)
    assert torch.allclose(one.solve(tri[:2] @ R.T), tri @ R.T, atol=1e-9)
    # handles stay hard constraints after the refinement
    q = tri[:2] + torch.tensor([[1.0, 2.0], [-3.0, 0.5]], dtype=torch.float64)
    assert torch.allclose(one.solve(q)[:2], q, atol=1e-10)


def test_iteration_arguments_are_checked(grid):
    v, f, h = grid
    with pytest.raises(InputError, match="iterations"):
        ARAPDeformer(v, f, h, iterations=-1)
    with pytest.raises(InputError, match="flip_rounds"):
        ARAPDeformer(v, f, h, flip_rounds=1.5)
    with pytest.raises(InputError, match="iterations"):
        ARAPDeformer(v, f, h).solve(v[h], iterations=True)
    with pytest.raises(InputError, match="acceleration"):
        ARAPDeformer(v, f, h, acceleration="fast")


def _char1_on_harness(motion):
    return character_on_harness("char1", motion)


def test_fold_of_the_closed_form_is_removed(shared_data):
    """char1 on the harness's crossing motion (the pre-calibration moderate): the two-step closed form inverts triangles on many frames
    (up to 3, 21 frames); the refinement with the flip guard leaves none."""
    mesh, q, arap = _char1_on_harness("crossing")
    before = arap.solve_report(q[8:36], iterations=0, flip_rounds=0)
    assert int(before.flipped.max()) > 0 and int((before.flipped > 0).sum()) >= 10
    after = arap.solve_report(q[8:36])
    assert int(after.flipped.max()) == 0 and after.unresolved_frames == []
    assert after.guarded_frames  # the guard did work
    assert torch.allclose(after.vertices[:, :q.shape[1]], q[8:36], atol=1e-8)
    from torchretarget.warp.distortion import flipped_triangles
    assert int(flipped_triangles(after.vertices, mesh.vertices, mesh.faces).max()) == 0


def test_first_root_matches_numpy_roots():
    from torchretarget.warp.flip_guard import _first_root
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal(200), rng.standard_normal(200)
    c = rng.random(200) + 0.1
    a[:20] = 0.0  # linear cases
    got = _first_root(a, b, c)
    for i in range(200):
        r = np.roots([a[i], b[i], c[i]] if a[i] != 0 else [b[i], c[i]])
        pos = [float(x.real) for x in np.atleast_1d(r) if abs(x.imag) < 1e-12 and x.real > 0]
        assert (got[i] == np.inf) if not pos else np.isclose(got[i], min(pos), rtol=1e-9)


def test_injective_descent_is_local_global_when_nothing_folds(grid):
    """On a mild motion no step is cut short: the guard's flip-free descent (region = the whole mesh) is the
    plain local/global iteration of the area energy, checked against the naive one; its energy falls."""
    from torchretarget.warp.distortion import arap_energy
    v, f, h = grid
    v = v + torch.from_numpy(np.random.default_rng(1).standard_normal(v.shape)) * 1.5
    arap = ARAPDeformer(v, f, h, flip_rounds=0)
    q = v[h] + torch.from_numpy(np.random.default_rng(2).standard_normal((len(h), 2))) * 6
    start = arap.solve(q, iterations=0)
    assert int((signed_areas(start, f) <= 0).sum()) == 0
    region = np.ones(f.shape[0], dtype=bool)
    x = start.numpy()
    energies = [float(arap_energy(start, v, f))]
    for it in range(1, 4):
        x = arap._guard.descent(x[None], region[None], 1, barrier=0.0)[0]
        energies.append(float(arap_energy(torch.from_numpy(x), v, f)))
    ref = _naive_local_global(v, f, h, q, start, 3, None, "area")
    assert np.allclose(x, ref.numpy(), atol=1e-8)
    assert all(b <= a * (1 + 1e-12) for a, b in zip(energies, energies[1:])) and energies[-1] < energies[0]


def test_flip_guard_clears_the_large_motion_locally(shared_data):
    """char1 on the harness's large motion: the refinement alone leaves inverted triangles on most frames
    (the guard that refactored the whole mesh left 1 on one frame); the patch guard leaves none, moves only
    the vertices near the folds (most of the mesh keeps the refined positions exactly) and, after its flip-free
    descents, costs little distortion over the unguarded (folded) refinement."""
    from torchretarget.warp.distortion import arap_energy, flipped_triangles
    mesh, q, arap = _char1_on_harness("large")
    plain = arap.solve_report(q, flip_rounds=0)
    assert int((plain.flipped > 0).sum()) >= 20
    after = arap.solve_report(q)
    assert int(flipped_triangles(after.vertices, mesh.vertices, mesh.faces).max()) == 0
    assert after.unresolved_frames == [] and after.guarded_frames == [int(b) for b in torch.nonzero(plain.flipped)]
    assert torch.allclose(after.vertices[:, :q.shape[1]], q, atol=1e-8)
    same = (after.vertices == plain.vertices).all(-1).to(torch.float64).mean(-1)  # (F,) share of untouched vertices
    assert float(same[after.guarded_frames].min()) > 0.5
    e_plain = float(arap_energy(plain.vertices, mesh.vertices, mesh.faces).mean())
    e_after = float(arap_energy(after.vertices, mesh.vertices, mesh.faces).mean())
    assert e_after < 1.1 * e_plain  # (its Newton descent can end below the folded 10-iteration refinement)


def test_flip_guard_of_a_clip_equals_frame_by_frame(shared_data):
    """The guard solves the patches of all guarded frames as one block-diagonal system per round (and one
    local step over all of them); per frame that is guarding the frame alone: same meshes, none inverted."""
    mesh, q, arap = _char1_on_harness("large")
    plain = arap.solve_report(q[4:16], flip_rounds=0)
    X = plain.vertices.numpy()[plain.flipped.numpy() > 0]
    assert X.shape[0] >= 3
    both = arap._guard.guard(X.copy(), 10, 12)
    alone = np.concatenate([arap._guard.guard(X[i:i + 1].copy(), 10, 12) for i in range(X.shape[0])])
    assert np.allclose(both, alone, atol=1e-9)
    assert not arap._guard.inverted(both).any() and not np.allclose(both, X)


def test_reweighted_descent_lowers_the_energy_without_inverting(shared_data, monkeypatch):
    """From the guard's stiffened, flip-free meshes (char1's large motion), each step of the reweighted
    flip-free descent keeps every triangle upright and never raises the energy, and five steps lower it over
    the clip (on char6, where the unweighted descent is cut to nothing, it is what lowers E/TPS
    0.294 -> 0.277 and 0.376 -> 0.305: docs/retarget2d.md)."""
    import torchretarget.warp.flip_guard as fg
    mesh, q, arap = _char1_on_harness("large")
    plain = arap.solve_report(q[4:16], flip_rounds=0)
    X = plain.vertices.numpy()[plain.flipped.numpy() > 0]
    g = arap._guard
    monkeypatch.setattr(fg, "GUARD_DESCENT_STEPS", 0)
    start = g.guard(X.copy(), 10, 12)
    assert not g.inverted(start).any()
    region = np.zeros(g.inverted(start).shape, dtype=bool)
    moved = np.abs(start - X).max(-1) > 0  # (G, V): the patches' vertices moved by the guard
    region[:] = (g.incidence @ moved.T.astype(np.float64)).T > 0
    x, energies = start, [g.energy(start)]
    for _ in range(5):
        x = g.descent(x, region, 1)
        assert not g.inverted(x).any()
        energies.append(g.energy(x))
    assert all((b <= a).all() for a, b in zip(energies, energies[1:]))
    assert energies[-1].sum() < energies[0].sum()
