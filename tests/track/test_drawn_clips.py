"""The capture harness on a real drawing (small), and the tracking behaviours of issue 10."""
from __future__ import annotations

import importlib.util
import pathlib
import warnings

import numpy as np
import pytest
import torch

from torchretarget.core.errors import InputError, RetargetWarning
from torchretarget.track.keypoints import track_contours, track_keypoints

ROOT = pathlib.Path(__file__).resolve().parents[2]
DRAWINGS = ROOT.parent / "shared" / "data" / "characters" / "animated-drawings"


def _plain():
    spec = importlib.util.spec_from_file_location("plain_capture", ROOT / "scripts" / "plain_capture.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def clip():
    from torchretarget.synthetic.drawn_clips import drawn_clip
    folder = DRAWINGS / "char1"
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent")
    torch.manual_seed(0)
    return drawn_clip(folder, n_frames=16, motion="moderate", style="paper", max_size=200)


def _err(pred, truth, mask0):
    ys, xs = np.nonzero(mask0)
    diag = np.hypot(np.ptp(xs), np.ptp(ys))
    return np.linalg.norm(np.asarray(pred, dtype=np.float64) - truth, axis=-1) / diag * 100


def test_plain_reference_carries_a_translation_exactly():
    # closed form: a shape that only translates is matched onto itself shifted; the TPS is that shift
    plain = _plain()
    yy, xx = np.mgrid[:80, :80]
    masks = np.stack([((xx - 30 - d) / 14.0) ** 2 + ((yy - 40) / 9.0) ** 2 <= 1 for d in (0, 3, 6)])
    kp = plain.plain_track(masks, np.array([[30.0, 40.0], [38.0, 42.0]]))
    assert np.allclose(kp[2] - kp[0], [[6.0, 0.0], [6.0, 0.0]], atol=0.3)


def test_harness_clip_keeps_its_truth(clip):
    # frame 0 is the drawing's rest pose, the truth lies on the rendered silhouette
    assert clip.images.shape[0] == 16 and clip.keypoints.shape == (16, len(clip.names), 2)
    from torchretarget.contour.geometry import distance_to_silhouette
    d = distance_to_silhouette(clip.masks, clip.keypoints.float())
    assert float(d.max()) <= 1.5


def test_star_rotation_of_a_rigidly_turned_skeleton():
    # closed form: a three-joint chain turned as a whole by 0.3 rad about its root: every joint's region
    # turns by 0.3, whatever bones meet there
    from torchretarget.synthetic.drawn_clips import _star_rotations
    rest = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 5.0]])
    c, s = np.cos(0.3), np.sin(0.3)
    paths = np.stack([rest, rest @ np.array([[c, s], [-s, c]]) + [3.0, -2.0]])
    angle = _star_rotations(paths, ["root", "elbow", "hand"], {"root": None, "elbow": "root", "hand": "elbow"})
    assert np.allclose(angle[0], 0.0) and np.allclose(angle[1], 0.3)


def test_joint_regions_follow_the_mesh_and_do_not_touch():
    # a 1 px grid strip 0..20 x 0..2 with joints at x = 2 and x = 8: each region reaches at most 0.45 of
    # the 6 px between them (2.7 px) along the mesh, and a vertex goes to its own joint
    from torchretarget.synthetic.drawn_clips import _region_handles
    xs, ys = np.meshgrid(np.arange(21.0), np.arange(3.0))
    grid = np.stack([xs.ravel(), ys.ravel()], 1)
    joints = np.array([[2.0, 1.0], [8.0, 1.0]])
    verts = np.vstack([joints, grid[~((grid[:, 1] == 1) & np.isin(grid[:, 0], (2, 8)))]])
    from scipy.spatial import Delaunay
    faces = Delaunay(verts).simplices
    hv, owner = _region_handles(verts, faces, 2, radius=10.0)
    d = np.linalg.norm(verts[hv] - joints[owner], axis=1)
    assert set(owner[:2]) == {0, 1} and d.max() <= 2.7 + 1e-9
    assert np.all(np.abs(verts[hv, 0] - joints[owner, 0]) < 3.0)  # no vertex given across to the other joint
    # a larger radius cap keeps the region within it
    hv, owner = _region_handles(verts, faces, 2, radius=1.0)
    assert np.linalg.norm(verts[hv] - joints[owner], axis=1).max() <= 1.0 + 1e-9


def test_joint_regions_move_the_drawing_round_a_joint_with_it(monkeypatch):
    # the region harness: the drawing round an interior joint moves rigidly with it, so the best rigid fit of
    # the mesh vertices near the joint carries the joint where its path puts it; with point handles ARAP
    # pulls a tent round the joint (char6's neck: 8.4 px off at frame 26 on the old harness)
    folder = DRAWINGS / "char6"
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent")
    import torchretarget.render.texture as texture
    from torchretarget.synthetic import drawn_clips
    real, seen = texture.render_textured, {}

    def spy(rgba, rest, faces, verts, **kw):  # the deformed mesh the clip is rendered from
        seen["verts"] = verts.double().numpy()
        return real(rgba, rest, faces, verts, **kw)

    monkeypatch.setattr(texture, "render_textured", spy)
    gaps = {}
    for region in (drawn_clips.JOINT_REGION, None):
        clip = drawn_clips.drawn_clip(folder, n_frames=8, motion="moderate", style="flat", max_size=200,
                                      joint_region=region)
        verts, f = seen["verts"], 5
        rest = verts[0]  # frame 0 is the rest pose, on the canvas
        k = clip.names.index("neck")
        j0, jt = clip.keypoints[0, k].numpy(), clip.keypoints[f, k].numpy()
        near = np.linalg.norm(rest - j0, axis=1) < 0.03 * 200
        a, b = rest[near] - rest[near].mean(0), verts[f, near] - verts[f, near].mean(0)
        u, _, vt = np.linalg.svd(a.T @ b)
        rot = u @ vt  # the rigid fit (Kabsch, row vectors) of the drawing round the neck
        gaps[region] = float(np.linalg.norm((j0 - rest[near].mean(0)) @ rot + verts[f, near].mean(0) - jt))
    assert gaps[drawn_clips.JOINT_REGION] < 0.05, gaps
    assert gaps[None] > 10 * gaps[drawn_clips.JOINT_REGION], gaps


def test_default_capture_beats_the_plain_method_on_a_drawing(clip):
    truth = clip.keypoints.numpy()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RetargetWarning)
        res = track_keypoints(clip.images, {n: tuple(truth[0, k]) for k, n in enumerate(clip.names)})
    ours = _err(res.keypoints, truth, clip.masks[0].numpy())
    plain = _err(_plain().plain_track(clip.masks.numpy(), truth[0]), truth, clip.masks[0].numpy())
    assert ours[1:].mean() < plain[1:].mean()
    assert ours.max() < plain.max() + 0.5
    assert ours[-1].mean() < 1.5


def test_foreground_finds_a_pale_paper_drawing():
    from torchretarget.image.foreground import foreground_masks
    from torchretarget.synthetic.drawn_clips import drawn_clip
    folder = DRAWINGS / "char6"
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent")
    c = drawn_clip(folder, n_frames=3, style="paper", max_size=200)
    m = foreground_masks(c.images)
    iou = (m & c.masks).sum((1, 2)).float() / (m | c.masks).sum((1, 2)).float()
    assert float(iou.min()) > 0.9, iou  # the fixed 0.1 threshold found only pieces of the outline


def _disc_clip(n=12):
    yy, xx = torch.meshgrid(torch.arange(96.0), torch.arange(96.0), indexing="ij")
    masks = torch.stack([((xx - 40 - 1.5 * f) / 20) ** 2 + ((yy - 48) / (14 + 0.3 * f)) ** 2 <= 1 for f in range(n)])
    return masks


def test_keypoint_just_outside_is_moved_with_a_warning_naming_it():
    masks = _disc_clip()
    with pytest.warns(RetargetWarning, match=r"nose \([0-9.]+ px\)"):
        res = track_keypoints(masks, {"nose": (60.8, 48.0), "centre": (40.0, 48.0)}, n_points=60)
    assert float(res.keypoints[0, 0, 0]) <= 60.0


def test_keypoint_far_outside_is_refused():
    with pytest.raises(InputError, match=r"nose at \(80\.0, 48\.0\), 20\.0 px off"):
        track_keypoints(_disc_clip(), {"nose": (80.0, 48.0), "centre": (40.0, 48.0)}, n_points=60)


def test_keyframes_anchor_changes_the_result():
    from torchretarget.contour.extract import outer_contours
    masks = _disc_clip(16)
    contours = outer_contours(masks, n_points=60)
    kp = torch.tensor([[40.0, 48.0], [50.0, 40.0], [30.0, 55.0]])
    none = track_contours(contours, masks, kp, anchor="none")
    key = track_contours(contours, masks, kp, anchor="keyframes")
    assert not torch.allclose(none.keypoints, key.keypoints)
    # the ellipse translates by 1.5 px a frame: both follow the centre
    assert float((key.keypoints[-1, 0] - torch.tensor([40 + 1.5 * 15, 48.0])).norm()) < 2.0


def test_low_confidence_warning_names_the_keypoints():
    from torchretarget.contour.extract import outer_contours
    masks = _disc_clip(6)
    contours = outer_contours(masks, n_points=60)
    with pytest.warns(RetargetWarning, match=r"frame 1 \(a [0-9.]+, b [0-9.]+"):
        track_contours(contours, masks, torch.tensor([[40.0, 48.0], [45.0, 50.0]]), keypoint_names=["a", "b"],
                       min_confidence=1.0)


def test_bone_prior_moves_the_less_certain_end():
    from torchretarget.track.keypoints import _hold_bones
    # closed form: one bone of rest length 10 stretched to 12; variances 1 and 3: the ends move 0.5 and 1.5
    pts = torch.tensor([[0.0, 0.0], [12.0, 0.0]], dtype=torch.float64)
    out = _hold_bones(pts, torch.tensor([1.0, 3.0], dtype=torch.float64), [(1, 0)], [10.0], tolerance=0.0)
    assert torch.allclose(out, torch.tensor([[0.5, 0.0], [10.5, 0.0]], dtype=torch.float64))
    # within the tolerance nothing moves; past it only back to its edge
    same = _hold_bones(pts, torch.ones(2, dtype=torch.float64), [(1, 0)], [11.0], tolerance=0.1)
    assert torch.equal(same, pts)
    edge = _hold_bones(pts, torch.ones(2, dtype=torch.float64), [(1, 0)], [10.0], tolerance=0.1)
    assert abs(float((edge[1] - edge[0]).norm()) - 11.0) < 1e-12


def test_bone_prior_leaves_a_lost_bone_alone():
    from torchretarget.track.keypoints import _BONE_LOST, _hold_bones
    # a bone at 1.5 times its length (past the limit): one end is lost, neither end is dragged
    pts = torch.tensor([[0.0, 0.0], [15.0, 0.0]], dtype=torch.float64)
    assert _BONE_LOST < 0.5
    assert torch.equal(_hold_bones(pts, torch.ones(2, dtype=torch.float64), [(1, 0)], [10.0], tolerance=0.0), pts)
    # a chain: the lost bone (a-b) is skipped, the held one (b-c, 12 for 10) is still corrected
    chain = torch.tensor([[0.0, 0.0], [15.0, 0.0], [27.0, 0.0]], dtype=torch.float64)
    out = _hold_bones(chain, torch.ones(3, dtype=torch.float64), [(1, 0), (2, 1)], [10.0, 10.0], tolerance=0.0)
    assert torch.allclose(out[0], chain[0]) and abs(float((out[2] - out[1]).norm()) - 10.0) < 1e-9


def test_laid_on_displacements_past_the_limit_are_left_out():
    from torchretarget.track.keypoints import _LAID_ON_LIMIT, _laid_on
    # dst: a 100 x 100 square outline (diagonal 141.4); warped points 1 px inside its left edge and one far
    # outside (no counterpart near it): the first lie on by 1 px, the far one is left at 0
    t = torch.linspace(0, 1, 41, dtype=torch.float64)[:-1]
    side = [torch.stack([100 * t, torch.zeros_like(t)], 1), torch.stack([torch.full_like(t, 100.0), 100 * t], 1),
            torch.stack([100 - 100 * t, torch.full_like(t, 100.0)], 1), torch.stack([torch.zeros_like(t), 100 - 100 * t], 1)]
    dst = torch.cat(side)[None]
    far = 100 * 2 ** 0.5 * _LAID_ON_LIMIT + 2.0
    warped = torch.tensor([[[1.0, 50.0], [1.0, 30.0], [-far, 50.0]]], dtype=torch.float64)
    laid = _laid_on(warped, dst)[0]
    assert torch.allclose(laid[:2], torch.tensor([[-1.0, 0.0], [-1.0, 0.0]], dtype=torch.float64), atol=1e-9)
    assert torch.equal(laid[2], torch.zeros(2, dtype=torch.float64))


def test_parents_must_name_every_keypoint():
    masks = torch.zeros(3, 40, 40, dtype=torch.bool)
    masks[:, 10:30, 10:30] = True
    from torchretarget.contour import outer_contours
    contours = outer_contours(masks, n_points=40)
    kps = torch.tensor([[15.0, 15.0], [25.0, 25.0]])
    with pytest.raises(InputError, match="missing b"):
        track_contours(contours, masks, kps, keypoint_names=["a", "b"], parents={"a": None})
    with pytest.raises(InputError, match="unknown parents c"):
        track_contours(contours, masks, kps, keypoint_names=["a", "b"], parents={"a": None, "b": "c"})
    with pytest.raises(InputError, match="bone_tolerance"):
        track_contours(contours, masks, kps, keypoint_names=["a", "b"], bone_tolerance=1.5)


def test_expected_error_is_monotone_and_follows_the_knots():
    from torchretarget.track.keypoints import _CALIBRATION, error_score, expected_error
    s = torch.linspace(0, 20, 400, dtype=torch.float64)
    e = expected_error(s, s)
    assert bool((e[1:] >= e[:-1] - 1e-12).all())
    x, y = np.asarray(_CALIBRATION).T
    # at a knot's score (sigma = spread = t gives score sqrt(t (t + 0.05))) the map returns the knot's value
    t = torch.tensor([(-0.05 + np.sqrt(0.0025 + 4 * x[5] ** 2)) / 2], dtype=torch.float64)
    assert abs(float(error_score(t, t)) - x[5]) < 1e-9
    assert abs(float(expected_error(t, t)) - y[5]) < 1e-9


def test_skeleton_and_confidence_on_a_drawing(clip):
    # the bone prior lowers the error on the drawing, and the confidence ranks the true errors
    from scipy.stats import spearmanr
    truth = clip.keypoints.numpy()
    kps = {n: tuple(truth[0, k]) for k, n in enumerate(clip.names)}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RetargetWarning)
        plain = track_keypoints(clip.masks, kps)
        skel = track_keypoints(clip.masks, kps, parents=clip.parents)
    e_plain = _err(plain.keypoints, truth, clip.masks[0].numpy())
    e_skel = _err(skel.keypoints, truth, clip.masks[0].numpy())
    assert e_skel[1:].mean() < e_plain[1:].mean()
    assert skel.expected_error.shape == skel.confidence.shape == (16, len(clip.names))
    assert spearmanr(skel.confidence[1:].ravel(), e_skel[1:].ravel())[0] < -0.2


@pytest.mark.parametrize("bad", [-0.1, float("nan")])
def test_joint_region_must_be_a_fraction_at_least_zero(bad):
    from torchretarget.synthetic.drawn_clips import drawn_clip
    with pytest.raises(InputError, match="joint_region"):
        drawn_clip(DRAWINGS / "char1", n_frames=4, joint_region=bad)
