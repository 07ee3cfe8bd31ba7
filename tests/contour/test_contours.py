"""Outer contours, arc-length resampling, orientation, and points against silhouettes."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy import ndimage

from torchretarget.contour import (distance_to_silhouette, inside, outer_contours, project_inside, resample_closed,
                                   signed_area)
from torchretarget.core.errors import InputError
from torchretarget.image import foreground_masks
from torchretarget.io import load_frames


def _disc(cx, cy, r, h=128, w=128):
    yy, xx = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64),
                            indexing="ij")
    return (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r


# ---------------------------------------------------------------- signed area, resampling (closed forms)

def test_signed_area_closed_form():
    ccw_on_screen = torch.tensor([[0.0, 0.0], [0.0, 2.0], [3.0, 2.0], [3.0, 0.0]])  # down, right, up: CCW (y down)
    assert signed_area(ccw_on_screen).item() == pytest.approx(-6.0)
    assert signed_area(ccw_on_screen.flip(0)[None]).tolist() == pytest.approx([6.0])
    tri = torch.tensor([[[1.0, 1.0], [1.0, 3.0], [5.0, 1.0]]], dtype=torch.float64)
    assert signed_area(tri).item() == pytest.approx(-4.0)


def test_resample_square_exact_points():
    square = torch.tensor([[0.0, 0.0], [0.0, 10.0], [10.0, 10.0], [10.0, 0.0]])
    out = resample_closed(square, 8)
    assert out.shape == (1, 8, 2)
    expected = torch.tensor([[0, 0], [0, 5], [0, 10], [5, 10], [10, 10], [10, 5], [10, 0], [5, 0]], dtype=torch.float32)
    assert torch.allclose(out[0], expected, atol=1e-5)


def test_resample_list_of_different_lengths_and_repeats():
    circle = torch.stack([torch.cos(torch.linspace(0, 2 * math.pi, 401)[:-1]),
                          torch.sin(torch.linspace(0, 2 * math.pi, 401)[:-1])], 1) * 20.0
    tri = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 0.0]])  # repeated closing vertex
    out = resample_closed([circle, tri], 12)
    assert out.shape == (2, 12, 2) and out.dtype == torch.float64  # a float64 input keeps float64
    spacing = (out[0] - out[0].roll(-1, 0)).norm(dim=1)
    assert (spacing.std() / spacing.mean()).item() < 1e-3
    assert torch.allclose(out[0].norm(dim=1), torch.tensor(20.0, dtype=torch.float64), atol=0.01)
    # perimeter 12 -> one point per unit length along the triangle
    tri_t = torch.tensor(tri[:-1])
    d = torch.cdist(out[1].double(), resample_closed(tri_t.double(), 1200)[0]).min(1).values
    assert d.max() < 0.02 and out[1, 0].tolist() == [0.0, 0.0]
    arc = resample_closed(tri_t.double(), 12)[0]
    assert torch.allclose(arc[:4], torch.tensor([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]], dtype=torch.float64))


def test_resample_matches_naive_loop():
    g = torch.Generator().manual_seed(3)
    poly = torch.rand(17, 2, generator=g, dtype=torch.float64) * 30
    n = 23
    out = resample_closed(poly, n)[0]
    closed = torch.cat([poly, poly[:1]])
    lengths = [(closed[i + 1] - closed[i]).norm().item() for i in range(17)]
    total = sum(lengths)
    for k in range(n):  # naive: walk the edges until the target arc length is reached
        t, i = k * total / n, 0
        while t > lengths[i]:
            t -= lengths[i]
            i += 1
        ref = closed[i] + (closed[i + 1] - closed[i]) * (t / lengths[i])
        assert torch.allclose(out[k], ref, atol=1e-9), k


def test_resample_gradcheck_and_errors():
    poly = (torch.rand(6, 2, dtype=torch.float64) * 10).requires_grad_()
    assert torch.autograd.gradcheck(lambda p: resample_closed(p, 9), (poly,))
    with pytest.raises(InputError, match="n: expected"):
        resample_closed(poly.detach(), 0)
    with pytest.raises(InputError, match="zero perimeter"):
        resample_closed(torch.ones(5, 2), 4)
    with pytest.raises(InputError, match=r"points\[1\]"):
        resample_closed([torch.rand(4, 2), torch.rand(4, 3)], 4)


# ---------------------------------------------------------------- contours of masks

@pytest.mark.parametrize("cx, cy, r", [(64.0, 60.0, 40.0), (50.3, 70.6, 36.0)])
def test_disc_contour_is_a_circle(cx, cy, r):
    c = outer_contours(_disc(cx, cy, r)[None], n_points=150)
    assert c.shape == (1, 150, 2) and c.dtype == torch.float32
    radius = (c[0].double() - torch.tensor([cx, cy], dtype=torch.float64)).norm(dim=1)
    assert abs(radius.mean().item() - r) < 0.5 and (radius - r).abs().max().item() < 1.0
    # orientation: counter-clockwise on screen <=> negative shoelace area in y-down coordinates
    area = signed_area(c)[0].item()
    assert area < 0 and abs(-area - math.pi * r * r) / (math.pi * r * r) < 0.02
    # and, independently, from the top of the disc CCW on screen goes left (x decreasing), then down
    assert c[0, 1, 0] < c[0, 0, 0] and c[0, 5, 1] > c[0, 0, 1]
    # starts at the top-most point
    assert c[0, 0, 1].item() == pytest.approx(c[0, :, 1].min().item(), abs=0.2)
    spacing = (c[0] - c[0].roll(-1, 0)).norm(dim=1)
    assert (spacing.std() / spacing.mean()).item() < 0.02
    assert spacing.mean().item() == pytest.approx(2 * math.pi * r / 150, rel=0.02)


def test_orientation_of_rectangle_and_start_point():
    m = torch.zeros(2, 40, 50, dtype=torch.bool)
    m[0, 10:30, 5:45] = True
    m[1, 2:20, 20:30] = True
    c = outer_contours(m, n_points=40, smooth_sigma=0)
    assert (signed_area(c) < 0).all()
    # unsmoothed, the contour runs midway between pixel centres; start = top-most then left-most
    assert c[0, 0].tolist() == [5.0, 9.5] and c[1, 0].tolist() == [20.0, 1.5]
    # the traced polygon encloses 20 x 40 pixels less 4 corners of 1/8 px; 40 chords cut a little more
    assert -signed_area(c)[0].item() == pytest.approx(20 * 40 - 0.5, rel=0.005)
    assert c[0, :, 0].min().item() == pytest.approx(4.5, abs=0.01)
    assert c[0, :, 1].max().item() == pytest.approx(29.5, abs=0.01)


def test_n_points_honoured_and_unbatched():
    m = _disc(40, 40, 32, 80, 80)
    for n in (8, 37, 150):
        c = outer_contours(m, n_points=n)
        assert c.shape == (n, 2) and torch.isfinite(c).all()


def test_too_many_points_refused_with_frame_name():
    m = torch.zeros(2, 20, 20, dtype=torch.bool)
    m[:, 5:10, 5:10] = True  # a 5x5 square: 16 boundary pixels
    outer_contours(m, n_points=16)
    with pytest.raises(InputError) as err:
        outer_contours(m, n_points=17, names=["a.png", "b.png"])
    assert "frame a.png" in str(err.value) and "16 boundary pixels" in str(err.value) and "17" in str(err.value)


def test_boundary_pixel_count_matches_naive():
    m = _disc(30, 30, 17, 64, 64).numpy()
    naive = int((m & ~ndimage.binary_erosion(m, ndimage.generate_binary_structure(2, 1))).sum())
    outer_contours(torch.from_numpy(m), n_points=naive)
    with pytest.raises(InputError, match=f"only {naive} boundary pixels"):
        outer_contours(torch.from_numpy(m), n_points=naive + 1)


def test_border_touching_and_holes_and_empty():
    m = torch.zeros(1, 30, 30, dtype=torch.bool)
    m[0, 0:30, 0:12] = True  # touches three image borders
    c = outer_contours(m, n_points=40)
    assert -signed_area(c).item() == pytest.approx(30 * 12, rel=0.02)
    ring = _disc(32, 32, 25, 64, 64) & ~_disc(32, 32, 12, 64, 64)
    c = outer_contours(ring, n_points=60)
    assert (c.double() - 32).norm(dim=1).min() > 23  # the outer boundary, not the hole's
    with pytest.raises(InputError, match="frame walk1: mask is empty"):
        outer_contours(torch.stack([m[0], torch.zeros(30, 30, dtype=torch.bool)]), n_points=20,
                       names=["walk0", "walk1"])
    with pytest.raises(InputError, match="n_points"):
        outer_contours(m, n_points=2)
    with pytest.raises(InputError, match="masks: expected shape"):
        outer_contours(torch.zeros(30, dtype=torch.bool))


# ---------------------------------------------------------------- points against silhouettes

def test_inside_rounding_and_image_bounds():
    m = torch.zeros(10, 12, dtype=torch.bool)
    m[3:6, 4:8] = True  # rows 3..5, cols 4..7
    pts = torch.tensor([[4.0, 3.0], [3.6, 3.0], [3.4, 3.0], [7.49, 5.49], [7.5, 5.0], [-1.0, 4.0], [50.0, 4.0]])
    assert inside(m, pts).tolist() == [True, True, False, True, False, False, False]
    batched = inside(torch.stack([m, ~m]), torch.stack([pts, pts]))
    assert batched.shape == (2, 7) and batched[1].tolist() == [False, False, True, False, True, False, False]
    shared = inside(m, torch.stack([pts, pts + 1.0, pts]))  # one (H, W) mask for every frame
    assert shared.shape == (3, 7) and torch.equal(shared[0], inside(m, pts))
    assert torch.equal(shared[1], inside(m, pts + 1))
    far = torch.tensor([[[30.0, 4.0], [5.0, 4.0]], [[-9.0, -9.0], [6.0, 3.0]]])
    moved = project_inside(m, far)
    assert moved.tolist() == [[[7.0, 4.0], [5.0, 4.0]], [[4.0, 3.0], [6.0, 3.0]]]
    assert distance_to_silhouette(m, far).flatten().tolist() == pytest.approx([23.0, 0.0, math.hypot(13, 12), 0.0])


def test_project_inside_matches_naive_nearest_pixel():
    g = torch.Generator().manual_seed(0)
    masks = torch.stack([_disc(20, 18, 8, 40, 48), _disc(30, 25, 6, 40, 48) | _disc(10, 8, 3, 40, 48)])
    pts = torch.rand(2, 30, 2, generator=g) * torch.tensor([60.0, 52.0]) - 6.0  # some outside the image
    out = project_inside(masks, pts)
    dist = distance_to_silhouette(masks, pts)
    ins = inside(masks, pts)
    assert inside(masks, out).all()
    assert torch.equal(out[ins], pts[ins]) and (dist[ins] == 0).all()
    for f in range(2):  # naive: every foreground pixel centre, nearest by brute force
        yx = torch.nonzero(masks[f]).double()
        cand = yx.flip(1)
        for k in range(30):
            if ins[f, k]:
                continue
            d = (cand - pts[f, k].double()).norm(dim=1)
            assert dist[f, k].item() == pytest.approx(d.min().item(), abs=1e-5)
            assert (out[f, k].double() - pts[f, k].double()).norm().item() == pytest.approx(d.min().item(), abs=1e-5)


def test_distance_matches_edt_on_pixel_centres():
    m = _disc(24, 20, 9, 40, 50).numpy()
    edt = ndimage.distance_transform_edt(~m)
    yy, xx = np.mgrid[0:40, 0:50]
    pts = torch.from_numpy(np.stack([xx.ravel(), yy.ravel()], 1).astype(np.float32))[None]
    d = distance_to_silhouette(torch.from_numpy(m), pts)[0].numpy()
    assert np.allclose(d, edt.ravel(), atol=1e-5)


def test_geometry_errors():
    m = torch.zeros(2, 10, 10, dtype=torch.bool)
    with pytest.raises(InputError, match="points: expected shape"):
        inside(m, torch.zeros(2, 3, 3))
    with pytest.raises(InputError, match="masks: expected 3 masks"):
        inside(m, torch.zeros(3, 4, 2))
    with pytest.raises(InputError, match="finite"):
        project_inside(m, torch.full((2, 1, 2), float("nan")))
    with pytest.raises(InputError, match="empty"):
        project_inside(m, torch.ones(2, 1, 2))


# ---------------------------------------------------------------- real data

def _check_real(masks, names, n_points=150):
    c = outer_contours(masks, n_points=n_points, names=names)
    assert c.shape == (masks.shape[0], n_points, 2) and torch.isfinite(c).all()
    area = -signed_area(c.double())
    pixels = masks.flatten(1).sum(1).double()
    assert (area > 0).all()  # counter-clockwise on screen
    assert ((area - pixels).abs() / pixels).max() < 0.06, (area, pixels)  # 150 chords cut a little
    # every point lies on the silhouette's edge: within a pixel diagonal of a foreground and of a
    # background pixel centre (outside the image counts as background: pad it)
    assert (distance_to_silhouette(masks, c) <= 1.5).all()
    padded = torch.nn.functional.pad(masks, (2, 2, 2, 2))
    assert (distance_to_silhouette(~padded, c + 2) <= 1.5).all()
    return c


def test_kenney_walk_contours(shared_data):
    folder = shared_data / "cartoon" / "kenney-toon"
    for character in ("maleAdventurer", "femaleAdventurer", "malePerson", "femalePerson", "robot", "zombie"):
        clip = load_frames(str(folder / f"{character}_walk*.png"))
        masks = foreground_masks(clip)
        _check_real(masks, clip.names)


def test_muybridge_contours(shared_data):
    clip = load_frames(shared_data / "cartoon" / "muybridge-horse")
    masks = foreground_masks(clip)
    c = _check_real(masks, clip.names)
    assert (c[:, :, 0].max(1).values - c[:, :, 0].min(1).values > 200).all()  # the horse spans the frame


def test_compiled_tracer_gives_find_contours_outer_loop():
    # naive reference: skimage's find_contours at level 0.5, the closed loop enclosing most area
    from scipy import ndimage
    from skimage import measure

    from torchretarget.contour import trace
    if not trace.available():
        pytest.skip("numba is not available: the tracer falls back to find_contours")
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(120):
        m = ndimage.binary_opening(rng.random((24, 30)) > 0.45)
        lab, n = ndimage.label(m)
        if n == 0:
            continue
        m = lab == 1 + np.argmax(np.bincount(lab.ravel())[1:])  # one 4-connected blob, holes and saddles kept
        rows, cols = np.flatnonzero(m.any(1)), np.flatnonzero(m.any(0))
        crop = m[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1]
        assert trace.single_component(crop)
        ours, _ = trace.trace_outer(crop)
        loops = [c for c in measure.find_contours(np.pad(crop, 1).astype(float), 0.5) if np.array_equal(c[0], c[-1])]
        area = [abs(0.5 * np.sum(c[:-1, 1] * np.roll(c[:-1, 0], -1) - np.roll(c[:-1, 1], -1) * c[:-1, 0])) for c in loops]
        ref = loops[int(np.argmax(area))][:-1, ::-1] - 1.0
        assert len(ours) == len(ref)
        start = int(np.flatnonzero(np.abs(ref - ours[0]).sum(1) < 1e-9)[0])
        ref = np.roll(ref, -start, 0)
        assert np.allclose(ref, ours) or np.allclose(np.roll(ref[::-1], 1, 0), ours)
        checked += 1
    assert checked > 100


def test_two_blobs_fall_back_to_the_largest_contour():
    m = torch.zeros(1, 40, 60, dtype=torch.bool)
    m[0, 5:10, 5:10] = True  # small blob, top-left: the tracer would start on it
    m[0, 15:35, 20:55] = True
    c = outer_contours(m, n_points=40)[0]
    assert float(c[:, 0].min()) > 18 and float(c[:, 1].min()) > 13


def test_nearest_on_contour_matches_a_dense_sampling_of_the_segments():
    from torchretarget.contour.geometry import nearest_on_contour
    # closed form: the unit square, a point off its right side lands on that side, one off a corner on it
    square = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]], dtype=torch.float64)
    got = nearest_on_contour(torch.tensor([[[1.5, 0.3], [2.0, 2.0], [0.4, 0.5]]], dtype=torch.float64), square)
    assert torch.allclose(got, torch.tensor([[[1.0, 0.3], [1.0, 1.0], [0.0, 0.5]]], dtype=torch.float64))
    # naive reference on finely sampled wobbly circles (150 vertices, as in tracking) and points near them:
    # every segment sampled at 2001 points, the nearest sample
    rng = np.random.default_rng(3)
    ang = np.linspace(0, 2 * np.pi, 150, endpoint=False)
    r = 50 + 5 * np.sin(3 * ang)[None] + rng.normal(scale=0.5, size=(2, 150))
    poly = np.stack([r * np.cos(ang), r * np.sin(ang)], -1)
    pa = rng.uniform(0, 2 * np.pi, size=(2, 40))
    pr = 50 + rng.uniform(-4, 4, size=(2, 40))
    pts = np.stack([pr * np.cos(pa), pr * np.sin(pa)], -1)
    t = np.linspace(0, 1, 2001)[:, None]
    for b in range(2):
        a, c = poly[b], np.roll(poly[b], -1, axis=0)
        samples = (a[:, None] + t[None] * (c - a)[:, None]).reshape(-1, 2)
        ref = samples[np.linalg.norm(pts[b][:, None] - samples[None], axis=-1).argmin(1)]
        out = nearest_on_contour(torch.from_numpy(pts[b:b + 1]), torch.from_numpy(poly[b:b + 1]))[0].numpy()
        assert np.abs(out - ref).max() < 2e-3
