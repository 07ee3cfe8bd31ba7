"""Shape context and chi-square cost: a naive reference, invariances, tangents, real contours."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from horse_shapes import horse_contour

from torchretarget.core.errors import InputError
from torchretarget.match import chi2_cost, contour_tangents, mean_pairwise_distance, shape_context

D64 = torch.float64


def star(n=150, arms=5, cx=60.0, cy=50.0, r0=30.0, r1=12.0):
    """A closed star contour, counter-clockwise on screen (y down), points uniform in angle."""
    t = torch.arange(n, dtype=D64) * (2 * math.pi / n)
    r = r0 + r1 * torch.cos(arms * t)
    return torch.stack([cx + r * torch.cos(t), cy - r * torch.sin(t)], -1)[None]


def naive_shape_context(pts, n_r, n_a, r_in, r_out, tangents=None):
    """Belongie's binning, one point pair at a time."""
    pts = pts.tolist()
    n = len(pts)
    mean = sum(math.dist(pts[i], pts[j]) for i in range(n) for j in range(n) if i != j) / (n * (n - 1))
    edges = [10 ** (math.log10(r_in) + k * (math.log10(r_out) - math.log10(r_in)) / (n_r - 1)) if n_r > 1 else r_out
             for k in range(n_r)]  # one ring: the disk r < r_out
    out = np.zeros((n, n_r * n_a))
    for i in range(n):
        for j in range(n):
            if i == j:
                continue
            dx, dy = pts[j][0] - pts[i][0], pts[j][1] - pts[i][1]
            r = math.hypot(dx, dy) / mean
            rb = sum(1 for e in edges if r >= e)  # number of edges passed
            if rb >= n_r:
                continue
            th = math.atan2(dy, dx)
            if tangents is not None:
                th -= math.atan2(tangents[i][1], tangents[i][0])
            th %= 2 * math.pi
            ab = min(int(th * n_a / (2 * math.pi)), n_a - 1)
            out[i, rb * n_a + ab] += 1
        out[i] /= max(out[i].sum(), 1)
    return out


def test_matches_naive_binning_and_sums_to_one():
    pts = torch.rand(1, 30, 2, dtype=D64) * 50
    settings = [(5, 12, 0.125, 2.0), (8, 4, 0.125, 2.0), (3, 7, 0.3, 1.2), (3, 4, 0.1, 0.5), (1, 6, 0.2, 1.5)]
    for n_r, n_a, r_in, r_out in settings:
        h = shape_context(pts, n_r, n_a, r_in, r_out)
        assert h.shape == (1, 30, n_r * n_a)
        np.testing.assert_allclose(h[0].numpy(), naive_shape_context(pts[0], n_r, n_a, r_in, r_out), atol=1e-12)
    h = shape_context(torch.rand(3, 40, 2) * 9)
    torch.testing.assert_close(h.sum(-1), torch.ones(3, 40))
    # With a small outer radius far points are left out: a histogram sums to 1, or is empty when
    # no other point lies within r_outer.
    h = shape_context(pts, 3, 4, 0.1, 0.5)
    sums = h.sum(-1)
    assert bool(((sums - 1).abs() < 1e-12).any())
    assert bool((((sums - 1).abs() < 1e-12) | (sums == 0)).all())


def test_rotation_invariant_matches_naive_with_tangents():
    pts = star(n=24)
    tan = contour_tangents(pts)
    h = shape_context(pts, 4, 6, 0.2, 2.0, rotation_invariant=True)
    np.testing.assert_allclose(h[0].numpy(), naive_shape_context(pts[0], 4, 6, 0.2, 2.0, tan[0].tolist()), atol=1e-12)


def test_invariant_to_translation_and_scale():
    pts = horse_contour(dtype=D64)
    h = shape_context(pts)
    moved = shape_context(pts * 3.7 + torch.tensor([-120.5, 33.25], dtype=D64))
    same = (h == moved).all(-1).double().mean()
    assert float(same) >= 0.99
    assert float((h - moved).abs().sum(-1).max()) <= 2.0 / 149 + 1e-12  # at most one count moved a bin


def test_rotation_invariance_only_when_asked():
    pts = horse_contour(dtype=D64)
    a = 0.9
    R = torch.tensor([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]], dtype=D64)
    rot = (pts - 100) @ R.T + 100
    inv, inv_rot = shape_context(pts, rotation_invariant=True), shape_context(rot, rotation_invariant=True)
    cost_inv = torch.diagonal(chi2_cost(inv, inv_rot), dim1=1, dim2=2)
    plain = torch.diagonal(chi2_cost(shape_context(pts), shape_context(rot)), dim1=1, dim2=2)
    assert float(cost_inv.mean()) < 1e-3
    assert float(plain.mean()) > 0.2


def test_contour_tangents_circle_and_orientation():
    n = 64
    t = torch.arange(n, dtype=D64) * (2 * math.pi / n)
    ccw = torch.stack([10 + 5 * torch.cos(t), 10 - 5 * torch.sin(t)], -1)[None]  # CCW on screen (y down)
    tan = contour_tangents(ccw)
    torch.testing.assert_close(tan.norm(dim=-1), torch.ones(1, n, dtype=D64))
    # Direction of travel of a screen-CCW circle: d/dt (cos t, -sin t) = (-sin t, -cos t).
    torch.testing.assert_close(tan[0], torch.stack([-torch.sin(t), -torch.cos(t)], -1), atol=1e-12, rtol=0)
    # The same circle listed clockwise gets the same tangent at each point.
    cw = ccw.flip(1)
    torch.testing.assert_close(contour_tangents(cw).flip(1), tan, atol=1e-12, rtol=0)
    # Rotation-invariant descriptors are therefore independent of the listing order.
    pts = star()
    torch.testing.assert_close(shape_context(pts.flip(1), rotation_invariant=True).flip(1),
                               shape_context(pts, rotation_invariant=True))


def test_chi2_against_naive_loop_and_range():
    a = torch.rand(2, 7, 10, dtype=D64)
    b = torch.rand(2, 9, 10, dtype=D64)
    a[a < 0.4] = 0
    b[b < 0.4] = 0
    a, b = a / a.sum(-1, keepdim=True), b / b.sum(-1, keepdim=True)
    ref = np.zeros((2, 7, 9))
    for s in range(2):
        for i in range(7):
            for j in range(9):
                for k in range(10):
                    x, y = float(a[s, i, k]), float(b[s, j, k])
                    if x + y > 0:
                        ref[s, i, j] += 0.5 * (x - y) ** 2 / (x + y)
    np.testing.assert_allclose(chi2_cost(a, b).numpy(), ref, atol=1e-12)
    # The differentiable path gives the same values.
    np.testing.assert_allclose(chi2_cost(a.requires_grad_(), b).detach().numpy(), ref, atol=1e-12)
    # Large shapes take the bin-by-bin path: same values.
    big_a = torch.rand(1, 400, 60, dtype=D64)
    big_b = torch.rand(1, 300, 60, dtype=D64)
    got = chi2_cost(big_a, big_b)
    sub = 0.5 * ((big_a[:, :20, None] - big_b[:, None, :20]) ** 2 / (big_a[:, :20, None] + big_b[:, None, :20])).sum(-1)
    torch.testing.assert_close(got[:, :20, :20], sub)
    h = shape_context(horse_contour(dtype=D64))
    c = chi2_cost(h, h)
    assert float(torch.diagonal(c, dim1=1, dim2=2).abs().max()) < 1e-12
    assert float(c.min()) >= 0 and float(c.max()) <= 1
    one_hot = torch.eye(4, dtype=D64)[None]
    torch.testing.assert_close(chi2_cost(one_hot, one_hot), 1 - one_hot)


def test_chi2_gradcheck_float64():
    a = (torch.rand(1, 3, 5, dtype=D64) + 0.1).requires_grad_()
    b = (torch.rand(1, 4, 5, dtype=D64) + 0.1).requires_grad_()
    assert torch.autograd.gradcheck(chi2_cost, (a, b))


def test_mean_pairwise_distance_and_batching():
    pts = torch.tensor([[[0.0, 0.0], [3.0, 4.0], [0.0, 4.0]]], dtype=D64)
    assert float(mean_pairwise_distance(pts)) == pytest.approx((5 + 4 + 3) / 3)
    many = torch.rand(5, 50, 2) * 80
    h = shape_context(many, rotation_invariant=True)
    for b in range(5):
        torch.testing.assert_close(h[b:b + 1], shape_context(many[b:b + 1], rotation_invariant=True))


def test_real_kenney_contours(shared_data):
    import imageio.v3 as iio

    frames = sorted((shared_data / "cartoon" / "kenney-toon").glob("maleAdventurer_walk*.png"))
    if not frames:
        pytest.skip("Kenney maleAdventurer walk frames are absent")
    from skimage import measure

    pts = []
    for f in frames:
        mask = iio.imread(f, mode="RGBA")[..., 3] > 127
        c = max(measure.find_contours(np.pad(mask.astype(float), 1), 0.5), key=len)[:, ::-1] - 1.0
        idx = np.linspace(0, len(c) - 1, 150, endpoint=False).astype(int)
        pts.append(c[idx])
    pts = torch.tensor(np.stack(pts), dtype=torch.float32)
    h = shape_context(pts)
    assert h.shape == (len(frames), 150, 60)
    assert bool(torch.isfinite(h).all())
    torch.testing.assert_close(h.sum(-1), torch.ones(len(frames), 150))
    c = chi2_cost(h[:-1], h[1:])
    # Consecutive frames of a walk are similar: each point has a close partner.
    assert float(c.min(-1).values.mean()) < 0.15


def test_bad_input_raises_named_errors():
    with pytest.raises(InputError, match="points"):
        shape_context(torch.rand(10, 2))
    with pytest.raises(InputError, match="n_radial"):
        shape_context(torch.rand(1, 10, 2), n_radial=0)
    with pytest.raises(InputError, match="r_inner"):
        shape_context(torch.rand(1, 10, 2), r_inner=2.0, r_outer=1.0)
    bad = torch.rand(1, 10, 2)
    bad[0, 2, 0] = float("inf")
    with pytest.raises(InputError, match="finite"):
        shape_context(bad)
    with pytest.raises(InputError, match="tangents"):
        shape_context(torch.rand(1, 10, 2), rotation_invariant=True, tangents=torch.rand(1, 9, 2))
    with pytest.raises(InputError, match="h2"):
        chi2_cost(torch.rand(1, 4, 6), torch.rand(1, 4, 5))
    with pytest.raises(InputError, match="non-negative"):
        chi2_cost(-torch.rand(1, 4, 6), torch.rand(1, 4, 6))


@pytest.mark.parametrize("kw", [{}, dict(n_radial=8, n_angular=4), dict(r_outer=0.8), dict(rotation_invariant=True)])
def test_sparse_count_chi2_equals_dense_chi2(kw):
    """match_shapes' chi-square from bin counts (distinct terms + embedding_bag) equals chi2_cost."""
    from torchretarget.match.shape_context import _chi2_counts, _sc_counts

    g = torch.Generator().manual_seed(3)
    t = torch.linspace(0, 2 * math.pi, 120)[:-1]
    base = torch.stack([60 + 30 * torch.cos(t) * (1 + 0.5 * torch.cos(3 * t)), 60 + 20 * torch.sin(t)], -1)
    src = base + 2 * torch.randn(5, 119, 2, generator=g)
    dst = base + 2 * torch.randn(5, 119, 2, generator=g)
    dst[1, :10] = 0.0  # coincident points
    src[2, :60] = src[2, :60] * 4  # a spread shape: rows that do not see every point
    full = {**dict(n_radial=5, n_angular=12, r_inner=0.125, r_outer=2.0, rotation_invariant=False), **kw}
    counts = _sc_counts(src, **full)
    assert counts.dtype == torch.int64 and bool((counts[..., -1] == 0).all())
    h_src = shape_context(src, **kw)
    torch.testing.assert_close(counts[..., :-1].float() / counts[..., :-1].sum(-1, keepdim=True).clamp_min(1), h_src)
    h_dst = shape_context(dst, **kw)
    top = 0.5 * (1.0 + h_dst.sum(-1))[:, None, :]
    sparse = _chi2_counts(counts, 1.0 / h_dst.transpose(1, 2).contiguous(), top)
    torch.testing.assert_close(sparse, chi2_cost(h_src, h_dst), atol=2e-6, rtol=0)
    # float64 the same way, and an empty src histogram (one point alone far away, r_outer small)
    lone = torch.cat([base[None].double(), torch.tensor([[[1e4, 1e4]]], dtype=torch.float64)], 1)
    c64 = _sc_counts(lone, 5, 12, 0.125, 0.5, False)
    assert int(c64[0, -1].sum()) == 0
    h64 = shape_context(dst[:1].double(), r_outer=0.5)
    ref = chi2_cost(shape_context(lone, r_outer=0.5), h64)
    got = _chi2_counts(c64, 1.0 / h64.transpose(1, 2).contiguous(), 0.5 * (1.0 + h64.sum(-1))[:, None, :])
    torch.testing.assert_close(got, ref, atol=1e-12, rtol=0)
