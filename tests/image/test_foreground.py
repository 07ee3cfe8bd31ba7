"""Foreground masks: each background model on synthetic frames, clean-up, refusals, real data."""
from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from scipy import ndimage

from torchretarget.core.errors import InputError, RetargetWarning
from torchretarget.image import (binary_closing, binary_opening, foreground_masks, foreground_stats,
                                 structuring_element)
from torchretarget.io import load_frames

H, W = 72, 96


def _ellipse(cx, cy, ax=18.0, ay=12.0, h=H, w=W):
    yy, xx = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32),
                            indexing="ij")
    return ((xx - cx) / ax) ** 2 + ((yy - cy) / ay) ** 2 <= 1.0


def _iou(a, b):
    a, b = a.bool(), b.bool()
    return (a & b).sum().item() / max((a | b).sum().item(), 1)


def _texture(h=H, w=W, seed=0):
    """A static, smooth but clearly textured background (stripes and blobs in colour)."""
    g = torch.Generator().manual_seed(seed)
    yy, xx = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32),
                            indexing="ij")
    r = 0.5 + 0.25 * torch.sin(xx / 5.0)
    gch = 0.5 + 0.25 * torch.cos(yy / 7.0 + xx / 11.0)
    b = 0.3 + 0.2 * torch.rand(1, generator=g) + 0.1 * torch.sin((xx + yy) / 9.0)
    return torch.stack([r, gch, b])


def _paint(bg, mask, colour=(0.95, 0.1, 0.1), noise=0.0):
    img = torch.where(mask[None], torch.tensor(colour).view(3, 1, 1), bg)
    if noise:
        img = img + noise * torch.randn_like(img)
    return img.clamp(0, 1)


def _moving_clip(n=9, noise=0.03, textured=True):
    """A character moving far enough that each pixel shows background in most frames."""
    bg = _texture() if textured else torch.tensor([0.2, 0.6, 0.3]).view(3, 1, 1).expand(3, H, W)
    truth = torch.stack([_ellipse(14 + 8.5 * i, 24 + 3 * i, 12, 9) for i in range(n)])
    frames = torch.stack([_paint(bg, m, noise=noise) for m in truth])
    return frames, truth, bg


# ---------------------------------------------------------------- each method

def test_alpha_method():
    truth = torch.stack([_ellipse(40, 30), _ellipse(55, 40)])
    rgba = torch.zeros(2, 4, H, W)
    rgba[:, :3] = torch.rand(2, 3, H, W)  # colours of transparent pixels are arbitrary
    rgba[:, 3] = truth.float()
    for method in ("alpha", "auto"):
        masks = foreground_masks(rgba, method=method)
        assert masks.shape == (2, H, W) and masks.dtype == torch.bool
        for m, t in zip(masks, truth):
            assert _iou(m, t) > 0.97


def test_median_on_static_textured_background():
    frames, truth, _ = _moving_clip()
    for method in ("median", "auto"):
        masks = foreground_masks(frames, method=method)
        ious = [_iou(m, t) for m, t in zip(masks, truth)]
        assert min(ious) > 0.97, ious


def test_background_image_method():
    bg = _texture(seed=3)
    truth = _ellipse(50, 35, 22, 15)
    frame = _paint(bg, truth, colour=(0.1, 0.1, 0.9), noise=0.04)
    masks = foreground_masks(frame[None], method="background", background=bg)
    assert _iou(masks[0], truth) > 0.97
    # an RGBA background (alpha 1) and an unbatched frame work the same
    rgba_bg = torch.cat([bg, torch.ones(1, H, W)])
    single = foreground_masks(frame, method="background", background=rgba_bg)
    assert single.shape == (H, W) and torch.equal(single, masks[0])


def test_color_key_method():
    key = (0.1, 0.8, 0.2)
    bg = torch.tensor(key).view(3, 1, 1).expand(3, H, W)
    truth = torch.stack([_ellipse(40, 36), _ellipse(60, 30)])
    frames = torch.stack([_paint(bg, t, colour=(0.8, 0.3, 0.6), noise=0.05) for t in truth])
    masks = foreground_masks(frames, method="color_key", color_key=key)
    assert min(_iou(m, t) for m, t in zip(masks, truth)) > 0.97


def test_auto_single_frame_uses_border_colour():
    bg = torch.tensor([0.9, 0.9, 0.85]).view(3, 1, 1).expand(3, H, W)
    truth = _ellipse(44, 33)
    frame = _paint(bg, truth, colour=(0.2, 0.2, 0.6), noise=0.03)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a single frame is not a failure of 'median'
        masks = foreground_masks(frame[None])
    assert _iou(masks[0], truth) > 0.97


def test_median_static_character_warns_and_falls_back():
    bg = torch.tensor([0.95, 0.95, 0.95]).view(3, 1, 1).expand(3, H, W)
    truth = _ellipse(45, 35)
    frames = torch.stack([_paint(bg, truth, colour=(0.1, 0.2, 0.7), noise=0.02) for _ in range(6)])
    with pytest.warns(RetargetWarning, match="median.*6 of 6 frames nearly empty"):
        masks = foreground_masks(frames, method="median")
    assert min(_iou(m, truth) for m in masks) > 0.97


def test_auto_static_character_on_plain_background_uses_border():
    bg = torch.tensor([0.3, 0.5, 0.9]).view(3, 1, 1).expand(3, H, W)
    truth = _ellipse(45, 40, 20, 25)  # touches nothing, never moves: the median would hold it
    frames = torch.stack([_paint(bg, truth, colour=(0.9, 0.8, 0.1), noise=0.03) for _ in range(5)])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        masks = foreground_masks(frames)
    assert min(_iou(m, truth) for m in masks) > 0.97


def test_auto_textured_background_uses_median():
    frames, truth, bg = _moving_clip()
    masks = foreground_masks(frames)
    assert min(_iou(m, t) for m, t in zip(masks, truth)) > 0.97
    # a single backdrop colour cannot explain this scene, so auto did not take the border colour
    border = bg[:, 0, :].median(dim=1).values.tolist()
    try:
        bad = foreground_masks(frames, method="color_key", color_key=border)
        worst = min(_iou(m, t) for m, t in zip(bad, truth))
    except InputError:  # refused (ambiguous blobs): as much a failure
        worst = 0.0
    assert worst < 0.5


def test_gray_frames_and_uint8():
    truth = _ellipse(40, 30)
    gray = torch.where(truth, 0.1, 0.8)[None, None].repeat(3, 1, 1, 1)
    gray[1] = torch.where(_ellipse(50, 36), 0.1, 0.8)
    masks = foreground_masks((gray * 255).round().to(torch.uint8), method="color_key", color_key=(0.8, 0.8, 0.8))
    assert _iou(masks[0], truth) > 0.97 and _iou(masks[1], _ellipse(50, 36)) > 0.97


# ---------------------------------------------------------------- clean-up

def test_holes_filled_specks_removed_largest_kept():
    ring = _ellipse(40, 34, 20, 16) & ~_ellipse(40, 34, 8, 6)
    small = _ellipse(85, 10, 4, 4)  # a second, much smaller blob
    raw = ring | small
    raw[60, 5] = raw[5, 60] = raw[66, 90] = True  # single-pixel specks
    rgba = torch.zeros(1, 4, H, W)
    rgba[:, 3] = raw.float()
    masks = foreground_masks(rgba, method="alpha")[0]
    filled = _ellipse(40, 34, 20, 16)
    assert _iou(masks, filled) > 0.98
    assert not masks[60, 5] and not masks[5, 60] and not masks[66, 90] and not masks[10, 85]
    assert ndimage.label(masks.numpy())[1] == 1
    kept_hole = foreground_masks(rgba, method="alpha", fill_holes=False)[0]
    assert not kept_hole[34, 40] and masks[34, 40]


def test_fill_holes_in_first_and_last_frames_of_a_stack():
    # scipy runs on the whole (F, H, W) stack at once: frames 0 and F-1 lie on its 3D border
    ring = _ellipse(40, 34, 20, 16) & ~_ellipse(40, 34, 6, 5)
    rgba = torch.zeros(3, 4, H, W)
    rgba[:, 3] = ring.float()
    masks = foreground_masks(rgba, method="alpha")
    assert bool(masks[:, 34, 40].all())


def test_fill_holes_matches_scipy():
    from torchretarget.image.foreground import _fill_holes
    rng = np.random.default_rng(2)
    m = rng.random((3, 30, 40)) > 0.4
    ours = _fill_holes(torch.from_numpy(m)).numpy()
    for i in range(3):
        assert np.array_equal(ours[i], ndimage.binary_fill_holes(m[i])), i


def test_cropping_to_the_union_box_changes_nothing(monkeypatch):
    import torchretarget.image.foreground as fg
    frames, _, _ = _moving_clip(n=5, textured=False, noise=0.05)
    frames[:, :, :, 60:] = frames[:, :, :1, :1]  # keep the scene's right part empty: a real crop
    for kwargs in ({"close_radius": 2}, {"close_radius": 3, "open_radius": 2}, {"fill_holes": False}):
        cropped = foreground_masks(frames, method="median", **kwargs)
        with monkeypatch.context() as mp:
            mp.setattr(fg, "_union_box", lambda masks, margin: None)
            whole = foreground_masks(frames, method="median", **kwargs)
        assert torch.equal(cropped, whole), kwargs
        assert fg._union_box(cropped, 2) is not None


def test_morphology_matches_kornia_reference():
    kornia = pytest.importorskip("kornia")
    m = torch.rand(3, 23, 29) > 0.55
    for r in (1, 2, 3):
        k = structuring_element(r)
        ref_open = kornia.morphology.opening(m[:, None].float(), k, engine="unfold")[:, 0] > 0.5
        ref_close = kornia.morphology.closing(m[:, None].float(), k, engine="unfold")[:, 0] > 0.5
        assert torch.equal(binary_opening(m, r), ref_open), r
        assert torch.equal(binary_closing(m, r), ref_close), r
    assert structuring_element(1).tolist() == [[0, 1, 0], [1, 1, 1], [0, 1, 0]]
    assert structuring_element(2).sum().item() == 21


def test_largest_component_matches_naive_loop():
    rng = np.random.default_rng(5)
    raw = torch.zeros(4, H, W, dtype=torch.bool)
    for i in range(4):
        for _ in range(6):  # overlapping ellipses of random sizes: blobs of distinct areas
            raw[i] |= _ellipse(rng.uniform(5, W - 5), rng.uniform(5, H - 5), rng.uniform(2, 12), rng.uniform(2, 9))
    rgba = torch.zeros(4, 4, H, W)
    rgba[:, 3] = raw.float()
    masks = foreground_masks(rgba, method="alpha", open_radius=0, close_radius=0, fill_holes=False,
                             blob_ambiguity=1.0)
    for i in range(4):  # naive: label each frame alone (4-connected), keep its largest blob
        lab, n = ndimage.label(raw[i].numpy())
        sizes = np.sort(np.bincount(lab.ravel())[1:])
        assert n >= 2 and sizes[-1] > sizes[-2]  # several blobs, a unique largest one
        assert torch.equal(masks[i], torch.from_numpy(lab == (np.argmax(np.bincount(lab.ravel())[1:]) + 1))), i


# ---------------------------------------------------------------- refusals

def test_ambiguous_blobs_refused_with_frame_and_areas():
    two = _ellipse(25, 36, 10, 10) | _ellipse(70, 36, 10, 10)
    rgba = torch.zeros(3, 4, H, W)
    rgba[:, 3] = _ellipse(40, 30).float()
    rgba[2, 3] = two.float()
    area = int(_ellipse(25, 36, 10, 10).sum())
    with pytest.raises(InputError) as err:
        foreground_masks(rgba, method="alpha", names=["a.png", "b.png", "c.png"])
    msg = str(err.value)
    assert "frame c.png" in msg and f"{area} and {area} pixels" in msg and "blob_ambiguity" in msg
    # unequal enough blobs pass and keep the larger
    uneven = _ellipse(25, 36, 14, 14) | _ellipse(70, 36, 10, 10)
    rgba[2, 3] = uneven.float()
    m = foreground_masks(rgba, method="alpha")
    assert m[2, 36, 25] and not m[2, 36, 70]


def test_empty_frame_refused_with_name():
    frames, _, _ = _moving_clip(n=5, textured=False, noise=0.0)
    rgba = torch.cat([frames, torch.ones(5, 1, H, W)], 1)
    rgba[:, 3] = torch.stack([_ellipse(20 + 10 * i, 30) for i in range(5)]).float()
    rgba[3, 3] = 0.0
    with pytest.raises(InputError, match=r"frame walk3\.png: no foreground"):
        foreground_masks(rgba, method="alpha", names=[f"walk{i}.png" for i in range(5)])
    with pytest.raises(InputError, match=r"frame 3: no foreground"):
        foreground_masks(rgba, method="alpha")


def test_bad_arguments():
    frames, _, _ = _moving_clip(n=3)
    with pytest.raises(InputError, match="method"):
        foreground_masks(frames, method="grabcut")
    with pytest.raises(InputError, match="alpha channel"):
        foreground_masks(frames, method="alpha")
    with pytest.raises(InputError, match="background: expected shape Cx72x96"):
        foreground_masks(frames, method="background", background=torch.zeros(3, 10, 10))
    with pytest.raises(InputError, match="background"):
        foreground_masks(frames, method="background")
    with pytest.raises(InputError, match="color_key"):
        foreground_masks(frames, method="color_key", color_key=(1.0, 2.0))
    with pytest.raises(InputError, match="threshold"):
        foreground_masks(frames, threshold=1.5)
    with pytest.raises(InputError, match="images: expected shape"):
        foreground_masks(torch.zeros(2, 5, 8, 8))
    with pytest.raises(InputError, match="names"):
        foreground_masks(frames, names=["a"])
    nan = frames.clone()
    nan[1, 0, 3, 3] = float("nan")
    with pytest.raises(InputError, match="finite"):
        foreground_masks(nan)


# ---------------------------------------------------------------- stats

def test_foreground_stats_closed_form():
    m = torch.zeros(2, 10, 12, dtype=torch.bool)
    m[0, 2:5, 3:9] = True  # rows 2..4, cols 3..8
    s = foreground_stats(m)
    assert s["area"].tolist() == [18, 0]
    assert s["fraction"][0].item() == pytest.approx(18 / 120)
    assert s["centroid"][0].tolist() == pytest.approx([5.5, 3.0])
    assert s["bbox"][0].tolist() == [3.0, 2.0, 8.0, 4.0]
    assert torch.isnan(s["bbox"][1]).all() and torch.isnan(s["centroid"][1]).all()


# ---------------------------------------------------------------- real data

def _naive_cleanup(alpha):
    """The clean-up redone with scipy, frame by frame: opening r=1 (cross), closing r=2 (5x5 less its
    corners), the largest 4-connected blob, holes filled. Outside the image counts as neither."""
    cross = ndimage.generate_binary_structure(2, 1)
    disc2 = np.ones((5, 5), bool)
    disc2[[0, 0, -1, -1], [0, -1, 0, -1]] = False
    out = []
    for a in alpha.numpy():
        m = a > 0.5
        pad = 4  # geodesic border: pad by replicating the edge, so the outside neither erodes nor grows
        m = np.pad(m, pad, mode="edge")
        m = ndimage.binary_dilation(ndimage.binary_erosion(m, cross), cross)
        m = ndimage.binary_erosion(ndimage.binary_dilation(m, disc2), disc2)[pad:-pad, pad:-pad]
        lab, n = ndimage.label(m)
        m = lab == np.argmax(np.bincount(lab.ravel())[1:]) + 1
        out.append(ndimage.binary_fill_holes(m))
    return torch.from_numpy(np.stack(out))


def _check_real(clip, masks):
    ref = _naive_cleanup(clip.images[:, 3])
    half = torch.from_numpy(ndimage.binary_fill_holes((clip.images[:, 3] > 0.5).numpy(),
                                                      structure=np.ones((1, 3, 3), bool)))
    assert masks.shape == ref.shape
    for name, m, r, a in zip(clip.names, masks, ref, half):
        lab, n = ndimage.label(m.numpy())
        assert n == 1, name
        assert 0.05 < m.float().mean().item() < 0.8, name
        # the reference fills every hole; a gap between two legs that touch in this frame only (the horse's
        # hind hooves on its last frame) is reopened: background (alpha <= 0.5) but for the cut where they touch
        reopened = r & ~m
        solid = reopened & (clip.images[list(clip.names).index(name), 3] > 0.5)
        assert int(solid.sum()) <= 0.1 * int(reopened.sum()), name
        assert _iou(m | reopened, r) > 0.99, name
        assert _iou(m, a) > 0.93, name  # the clean-up changes little of the half-coverage silhouette


def test_kenney_walk_frames(shared_data):
    folder = shared_data / "cartoon" / "kenney-toon"
    for character in ("maleAdventurer", "femaleAdventurer", "malePerson", "femalePerson", "robot", "zombie"):
        clip = load_frames(str(folder / f"{character}_walk*.png"))
        assert len(clip.names) == 8
        masks = foreground_masks(clip)  # auto -> alpha (the PNGs are transparent)
        _check_real(clip, masks)


def test_muybridge_frames(shared_data):
    clip = load_frames(shared_data / "cartoon" / "muybridge-horse")
    masks = foreground_masks(clip)
    _check_real(clip, masks)
    # composited on white, the horse (registered: its body barely moves, so the median background
    # would hold it) segments by its plain border colour under 'auto', and by a colour key
    rgb = clip.images[:, :3] * clip.images[:, 3:] + (1 - clip.images[:, 3:])
    for kwargs in ({"method": "auto"}, {"method": "color_key", "color_key": (1.0, 1.0, 1.0)}):
        by_colour = foreground_masks(rgb, names=clip.names, **kwargs)
        assert min(_iou(a, b) for a, b in zip(by_colour, masks)) > 0.9, kwargs


def test_gap_sealed_between_limbs_reopens_but_a_moving_inside_stays_filled():
    # a fork: two arms on a bar; in frame 1 their tips bend in and come within 2 px (the closing bridges
    # them and the background between the arms would be filled as a hole); a drawn ring moves 3 px
    fork = torch.zeros(H, W, dtype=torch.bool)
    fork[50:58, 20:76] = True
    fork[14:58, 20:28] = True
    fork[14:58, 68:76] = True
    bent = fork.clone()
    bent[14:20, 20:47] = True
    bent[14:20, 49:76] = True
    rgba = torch.zeros(2, 4, H, W)
    rgba[0, 3], rgba[1, 3] = fork.float(), bent.float()
    masks = foreground_masks(rgba, method="alpha")
    assert not masks[1, 35, 48] and not masks[1, 17, 47] and not masks[1, 17, 48]  # inside and gap open again
    assert masks[1, 17, 30] and masks[1, 17, 60] and masks[1, 40, 24]  # the arms are whole
    # without the frame before (one frame) the same sealed gap is filled, as holes are
    assert foreground_masks(rgba[1:], method="alpha")[0, 35, 48]
    # an outline drawing's inside that moves on by a sliver is not a gap
    ring = torch.zeros(2, 4, H, W)
    for f, cx in enumerate((40, 43)):
        ring[f, 3] = (_ellipse(cx, 34, 20, 16) & ~_ellipse(cx, 34, 17, 13)).float()
    masks = foreground_masks(ring, method="alpha")
    assert bool(masks[:, 34, 42].all()) and bool(masks[1, 34, 58])
