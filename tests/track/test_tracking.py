"""Key-point tracking: closed-form motions, synthetic ground truth, real clips, bad input."""
import warnings

import pytest
import torch

from torchretarget.core.errors import InputError, RetargetWarning
from torchretarget.synthetic.cartoon import synthetic_cartoon
from torchretarget.track import track_keypoints


def test_rigid_translation_is_tracked_exactly():
    clip = synthetic_cartoon(n_frames=2, width=160, height=160)
    mask0 = clip.masks[0]
    shifted = torch.roll(mask0, shifts=(3, 5), dims=(0, 1))  # 5 px right, 3 px down
    kps = clip.joints[0, [0, 2, 5, 11]]
    result = track_keypoints(torch.stack([mask0, shifted]), kps)
    moved = result.keypoints[1] - result.keypoints[0]
    assert torch.allclose(moved, torch.tensor([5.0, 3.0]).expand_as(moved), atol=0.6)
    assert result.confidence.shape == (2, 4)
    assert float(result.confidence[1].min()) > 0.5


def test_synthetic_walk_accuracy_does_not_drift():
    clip = synthetic_cartoon(n_frames=48, width=256, height=256, motion="walk")
    result = track_keypoints(clip.masks, clip.joints[0], keypoint_names=clip.joint_names)
    err = (result.keypoints - clip.joints).norm(dim=-1)  # (F, K)
    diag = float((result.contours[0].amax(0) - result.contours[0].amin(0)).norm())
    assert not torch.isnan(result.keypoints).any()
    mean_pct = 100 * float(err.mean()) / diag
    assert mean_pct < 2.0, f"mean key-point error {mean_pct:.2f}% of the bbox diagonal"
    # no drift: the last quarter is not much worse than the first quarter
    per_frame = err.mean(1)
    q = len(per_frame) // 4
    assert float(per_frame[-q:].mean()) < 2.0 * float(per_frame[1:q + 1].mean()) + 0.01 * diag


@pytest.mark.parametrize("motion", ["wave", "jump"])
def test_other_motions_track(motion):
    clip = synthetic_cartoon(n_frames=40, width=200, height=200, motion=motion, seed=3)
    result = track_keypoints(clip.masks, clip.joints[0])
    diag = float((result.contours[0].amax(0) - result.contours[0].amin(0)).norm())
    err = (result.keypoints - clip.joints).norm(dim=-1)
    assert 100 * float(err.mean()) / diag < 3.0


def test_anchor_reduces_drift_against_chain_only():
    clip = synthetic_cartoon(n_frames=60, width=200, height=200, motion="walk", cycles=2.0)
    errs = {}
    for anchor in ("none", "first"):
        r = track_keypoints(clip.masks, clip.joints[0], anchor=anchor)
        errs[anchor] = float((r.keypoints[-10:] - clip.joints[-10:]).norm(dim=-1).mean())
    assert errs["first"] <= errs["none"] * 1.05


def test_anchor_share_says_how_much_the_anchor_was_used():
    clip = synthetic_cartoon(n_frames=16, width=160, height=160, motion="walk")
    first = track_keypoints(clip.masks, clip.joints[0], anchor="first")
    none = track_keypoints(clip.masks, clip.joints[0], anchor="none")
    assert first.anchor_share.shape == first.confidence.shape
    assert float(first.anchor_share[0].abs().max()) == 0.0  # frame 0 is given
    assert float(none.anchor_share.abs().max()) == 0.0  # no anchored estimate
    share = first.anchor_share[1:]
    assert bool(((share >= 0) & (share <= 1)).all()) and float(share.max()) > 0.0
    # on frame 1 the anchor's match (frame 0 -> 1) is the chain's own: it is skipped, not counted twice, so
    # frame 1 is the chain's alone (the same key-points and deviation as without an anchor, share 0) and
    # the spread is reported as unknown (the deviation)
    assert float(first.anchor_share[1].abs().max()) == 0.0
    assert torch.equal(first.keypoints[1], none.keypoints[1]) and torch.equal(first.sigma[1], none.sigma[1])
    assert torch.equal(first.spread[1], first.sigma[1]) and torch.equal(none.spread[1], none.sigma[1])


def test_keypoints_stay_inside_the_silhouette():
    from torchretarget.contour.geometry import distance_to_silhouette
    clip = synthetic_cartoon(n_frames=24, width=160, height=160)
    result = track_keypoints(clip.masks, clip.joints[0])
    d = distance_to_silhouette(clip.masks, result.keypoints)
    assert float(d.max()) <= 1.0


def test_images_and_masks_give_the_same_tracks():
    clip = synthetic_cartoon(n_frames=12, width=128, height=128)
    from_masks = track_keypoints(clip.masks, clip.joints[0])
    from_images = track_keypoints(clip.images, clip.joints[0])
    # the foreground stage recovers the silhouettes, so both tracks are within the tracking accuracy
    diag = float((from_masks.contours[0].amax(0) - from_masks.contours[0].amin(0)).norm())
    for result in (from_masks, from_images):
        assert float((result.keypoints - clip.joints).norm(dim=-1).mean()) < 0.02 * diag
    assert float((from_masks.keypoints - from_images.keypoints).norm(dim=-1).mean()) < 0.02 * diag


def test_keypoint_outside_first_silhouette_is_refused_by_name():
    clip = synthetic_cartoon(n_frames=4, width=128, height=128)
    with pytest.raises(InputError, match="nowhere"):
        track_keypoints(clip.masks, {"head": clip.joints[0, 2].tolist(), "nowhere": [2.0, 2.0]})


def test_topology_change_warns_and_names_the_frame():
    clip = synthetic_cartoon(n_frames=6, width=128, height=128)
    masks = clip.masks.clone()
    # frame 3 becomes a disc: no sensible match with its neighbours
    yy, xx = torch.meshgrid(torch.arange(128), torch.arange(128), indexing="ij")
    masks[3] = (xx - 64) ** 2 + (yy - 64) ** 2 <= 30 ** 2
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = track_keypoints(masks, clip.joints[0, [0, 2]], keep_inside=True)
    messages = [str(w.message) for w in caught if issubclass(w.category, RetargetWarning)]
    assert any("frame 3" in m for m in messages), messages
    assert 3 in result.failed
    assert float(result.confidence[3].mean()) < 0.3


def test_real_kenney_walk(shared_data):
    from torchretarget.contour.geometry import distance_to_silhouette
    folder = shared_data / "cartoon" / "kenney-toon"
    kps = {"head": [48, 55], "pelvis": [48, 100], "left_hand": [21, 100], "right_hand": [75, 97],
           "left_foot": [31, 119], "right_foot": [67, 117]}
    result = track_keypoints(str(folder / "maleAdventurer_walk*.png"), kps)
    assert result.keypoints.shape == (8, 6, 2)
    assert not torch.isnan(result.keypoints).any() and not torch.isnan(result.confidence).any()
    assert float(distance_to_silhouette(result.masks, result.keypoints).max()) <= 3.0
    # a walk cycle: the feet move, the head stays roughly above the pelvis
    assert float((result.keypoints[:, 4] - result.keypoints[0, 4]).norm(dim=-1).max()) > 2.0
    assert float((result.keypoints[:, 0, 0] - result.keypoints[:, 1, 0]).abs().max()) < 15.0


def test_real_muybridge_horse(shared_data):
    from torchretarget.contour.geometry import distance_to_silhouette
    folder = shared_data / "cartoon" / "muybridge-horse"
    kps = {"head": [355, 130], "withers": [265, 125], "croup": [115, 135], "belly": [200, 170]}
    result = track_keypoints(str(folder / "horse_*.png"), kps)
    assert result.keypoints.shape == (13, 4, 2)
    assert torch.isfinite(result.keypoints).all() and torch.isfinite(result.confidence).all()
    assert float(distance_to_silhouette(result.masks, result.keypoints).max()) <= 3.0
    # the body moves less than the whole silhouette's size between frames
    step = (result.keypoints[1:] - result.keypoints[:-1]).norm(dim=-1)
    assert float(step.max()) < 80.0


def test_abrupt_silhouette_change_is_warned_with_its_frame():
    clip = synthetic_cartoon(n_frames=6, width=128, height=128)
    masks = clip.masks.clone()
    masks[4, 75:, :] = False  # frame 4 loses its legs
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        track_keypoints(masks, clip.joints[0, [0, 2]])
    messages = [str(w.message) for w in caught if issubclass(w.category, RetargetWarning)]
    assert any(m.startswith("frame 4") and "topology" in m for m in messages), messages
    assert not any(m.startswith("frame 2") and "topology" in m for m in messages)
