"""Iterative shape matching: shuffled contours, outliers, bent copies, rotation, batching, real frames."""
from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch
from horse_shapes import bend, horse_contour

from torchretarget.core.errors import InputError, RetargetWarning
from torchretarget.match import ShapeMatch, match_shapes
from torchretarget.warp import tps_transform

N = 150


def cyclic_error(idx, truth, n):
    return ((idx - truth + n // 2) % n - n // 2).abs()


@pytest.fixture(scope="module")
def horse():
    return horse_contour()


@pytest.mark.parametrize("locality", [0.0, 0.1])
def test_recovers_permutation_of_shuffled_jittered_contour(horse, locality):
    perm = torch.randperm(N)
    dst = horse[:, perm] + 0.3 * torch.randn(1, N, 2)
    truth = torch.argsort(perm)  # src point i sits at dst position truth[i]
    r = match_shapes(horse, dst, locality=locality)
    assert isinstance(r, ShapeMatch)
    assert r.indices.shape == (1, N) and r.indices.dtype == torch.int64
    assert float((r.indices[0] == truth).float().mean()) >= 0.95
    assert float(r.inlier_fraction[0]) >= 0.95
    assert 0 <= float(r.cost[0]) < 0.1
    # The TPS is fitted on the matches: it nearly maps each src point onto its partner.
    assert float((r.warped - dst[:, truth]).norm(dim=-1).mean()) < 1.0


def test_points_without_partner_go_to_dummies(horse):
    cluster = torch.tensor([400.0, 60.0]) + 8 * torch.randn(15, 2)
    # Extra dst points: no src point takes them.
    r = match_shapes(horse, torch.cat([horse, cluster[None]], 1))
    assert int((r.indices[0] >= N).sum()) == 0
    assert float((r.indices[0] == torch.arange(N)).float().mean()) >= 0.95
    # Extra src points: they are matched to dummies (-1), and the contour still matches.
    for locality in [0.0, 0.1]:
        r = match_shapes(torch.cat([horse, cluster[None]], 1), horse, locality=locality)
        assert float((r.indices[0, N:] == -1).float().mean()) >= 0.9
        assert float((r.indices[0, :N] == torch.arange(N)).float().mean()) >= 0.95
        assert float(r.inlier_fraction[0]) == pytest.approx(float((r.indices[0] >= 0).float().mean()))


@pytest.mark.parametrize("method", ["hungarian", "sinkhorn"])
def test_bent_copy_correspondence_and_tps(horse, method):
    dst = bend(horse, 0.0015)  # ends move by up to 16 % of the bounding-box diagonal
    diag = float((horse.max(1).values - horse.min(1).values).norm())
    assert float((dst - horse).norm(dim=-1).max()) > 0.1 * diag
    r = match_shapes(horse, dst, method=method)
    err = cyclic_error(r.indices[0], torch.arange(N), N)
    ok = r.indices[0] >= 0
    assert float((ok & (err <= 1)).float().mean()) >= 0.95
    if method == "hungarian":
        assert float((r.indices[0] == torch.arange(N)).float().mean()) >= 0.95
    assert float((r.warped - dst).norm(dim=-1).mean()) < 0.01 * diag
    # The returned TPS is the map: applied to src it gives `warped`, and it is smooth in between.
    torch.testing.assert_close(tps_transform(r.tps, horse), r.warped, atol=1e-3, rtol=0)
    mid = 0.5 * (horse + horse.roll(-1, 1))
    assert float((tps_transform(r.tps, mid) - 0.5 * (dst + dst.roll(-1, 1))).norm(dim=-1).mean()) < 0.01 * diag


def test_annealed_rounds_beat_a_single_stiff_round(horse):
    dst = bend(horse, 0.002)
    one = match_shapes(horse, dst, regularization=(1.0,))
    three = match_shapes(horse, dst)
    e1 = float((one.warped - dst).norm(dim=-1).mean())
    e3 = float((three.warped - dst).norm(dim=-1).mean())
    assert e3 < e1


def test_rotation_invariant_matching_of_rotated_copy(horse):
    a = 1.0
    R = torch.tensor([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    dst = (horse - 200) @ R.T + 200
    r = match_shapes(horse, dst, rotation_invariant=True, locality=0.0)
    assert float((cyclic_error(r.indices[0], torch.arange(N), N) <= 1).float().mean()) >= 0.95
    assert float((r.warped - dst).norm(dim=-1).mean()) < 1.0
    plain = match_shapes(horse, dst, rotation_invariant=False, locality=0.0)
    assert float((cyclic_error(plain.indices[0], torch.arange(N), N) <= 1).float().mean()) < 0.5


def test_batched_equals_one_by_one(horse):
    srcs = torch.cat([horse, bend(horse, 0.001), horse + 5, horse * 0.5])
    dsts = torch.cat([bend(horse, 0.0015), bend(horse, -0.001), horse[:, torch.randperm(N)], bend(horse * 0.5, 0.002)])
    batched = match_shapes(srcs, dsts)
    for b in range(4):
        one = match_shapes(srcs[b:b + 1], dsts[b:b + 1])
        assert torch.equal(one.indices, batched.indices[b:b + 1])
        torch.testing.assert_close(one.warped, batched.warped[b:b + 1], atol=1e-3, rtol=0)
        torch.testing.assert_close(one.cost, batched.cost[b:b + 1])


def test_too_few_inliers_keeps_previous_warp_with_warning(horse):
    far = torch.rand(1, N, 2) * 5 + 2000  # a blob far away: everything is an outlier with locality
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        r = match_shapes(horse, far, locality=5.0, outlier_cost=0.05)
    assert any(issubclass(w.category, RetargetWarning) for w in rec)
    assert float(r.inlier_fraction[0]) < 0.02
    torch.testing.assert_close(r.warped, horse, atol=1e-2, rtol=0)  # identity kept
    assert bool(torch.isfinite(r.cost).all())


def test_real_kenney_walk(shared_data):
    import imageio.v3 as iio
    from skimage import measure

    folder = shared_data / "cartoon" / "kenney-toon"
    files = [folder / f"maleAdventurer_walk{i}.png" for i in range(8)]
    if not all(f.exists() for f in files):
        pytest.skip("Kenney maleAdventurer walk frames are absent")
    conts = []
    for f in files:
        mask = iio.imread(f, mode="RGBA")[..., 3] > 127
        c = max(measure.find_contours(np.pad(mask.astype(float), 1), 0.5), key=len)[:, ::-1] - 1.0
        closed = np.vstack([c, c[:1]])
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
        t = np.linspace(0.0, s[-1], N, endpoint=False)
        conts.append(np.stack([np.interp(t, s, closed[:, 0]), np.interp(t, s, closed[:, 1])], 1))
    c = torch.tensor(np.stack(conts), dtype=torch.float32)
    for method in ["hungarian", "sinkhorn"]:
        r = match_shapes(c[:-1], c[1:], method=method)
        assert bool(torch.isfinite(r.warped).all()) and bool(torch.isfinite(r.cost).all())
        assert float(r.inlier_fraction.min()) > 0.8
        # The warped contour lies on the next frame's contour (chamfer, pixels of a 96x128 frame).
        d = torch.cdist(r.warped, c[1:]).min(2).values
        assert float(d.mean()) < 1.5
        # Matched points are near their partners.
        ok = r.indices >= 0
        partner = torch.gather(c[1:], 1, r.indices.clamp_min(0)[..., None].expand(-1, -1, 2))
        assert float((r.warped - partner).norm(dim=-1)[ok].mean()) < 2.0


def test_bad_input_raises_named_errors(horse):
    with pytest.raises(InputError, match="dst"):
        match_shapes(horse, torch.rand(2, N, 2))
    with pytest.raises(InputError, match="method"):
        match_shapes(horse, horse, method="greedy")
    with pytest.raises(InputError, match="regularization"):
        match_shapes(horse, horse, regularization=())
    with pytest.raises(InputError, match=r"regularization\[1\]"):
        match_shapes(horse, horse, regularization=(1.0, -0.1))
    with pytest.raises(InputError, match="outlier_cost"):
        match_shapes(horse, horse, outlier_cost=0)
    with pytest.raises(InputError, match="locality"):
        match_shapes(horse, horse, locality=-1)
    with pytest.raises(InputError, match="at least 3"):
        match_shapes(horse[:, :2], horse)


@pytest.mark.parametrize("method", ["hungarian", "sinkhorn"])  # the compiled path checks its numpy copies
@pytest.mark.parametrize("which", ["src", "dst"])
def test_non_finite_points_are_named(horse, method, which):
    bad = horse.clone()
    bad[0, 7, 1] = float("nan")
    args = (bad, horse) if which == "src" else (horse, bad)
    with pytest.raises(InputError, match=rf"{which}: expected finite values, found nan at index \(0, 7, 1\)"):
        match_shapes(*args, method=method)
