"""2D key-point corrections propagated with the keyframe alpha weights."""
import pytest
import torch

from torchretarget.core.errors import InputError
from torchretarget.track.refine import refine_keypoints
from torchretarget.track.result import CaptureResult

NAMES = ["head", "hand", "foot"]


def _capture(n=20):
    t = torch.arange(n, dtype=torch.float32)
    kp = torch.stack([torch.stack([10 + t, 5 + 0.5 * t], -1) + 20 * k for k in range(3)], 1)  # (F, 3, 2)
    return CaptureResult(kp, torch.full((n, 3), 0.7), NAMES, [f"frame_{i:04d}" for i in range(n)],
                         torch.zeros(n, 4, 2), torch.zeros(n, 2, 2, dtype=torch.bool),
                         torch.zeros(n - 1, 4, dtype=torch.long), torch.zeros(n - 1), [])


def test_correction_propagates_between_neighbouring_keyframes():
    cap = _capture()
    target = cap.keypoints[6, 1] + torch.tensor([5.0, -10.0])
    res = refine_keypoints(cap, {6: {"hand": target.tolist()}}, previous_keyframes=[1, 15])
    assert res.recomputed == [2, 3, 4, 5, 7, 8, 9, 10, 11, 12, 13, 14] and res.keyframes == [0, 1, 6, 15]
    assert torch.allclose(res.keypoints[6, 1], target)
    change = res.keypoints - cap.keypoints
    for f in [0, 1, 15, 16, 19]:
        assert torch.equal(res.keypoints[f], cap.keypoints[f])
    assert torch.equal(change[:, [0, 2]], torch.zeros_like(change[:, [0, 2]]))  # other points untouched
    # a tent: linear ramps up to frame 6 and down to 15, no step
    assert torch.allclose(change[4, 1], torch.tensor([5.0, -10.0]) * 3 / 5, atol=1e-5)
    assert torch.allclose(change[10, 1], torch.tensor([5.0, -10.0]) * 5 / 9, atol=1e-5)
    steps = (change[2:16, 1] - change[1:15, 1]).norm(dim=-1)
    assert steps.max() <= torch.tensor([5.0, -10.0]).norm() / 5 + 1e-5
    assert res.confidence[6, 1] == 1 and res.confidence[6, 0] == pytest.approx(0.7)
    assert torch.equal(res.capture.keypoints, res.keypoints) and res.capture.frames == cap.frames


def test_two_corrections_the_nearer_one_weighs_more():
    cap = _capture()
    up, down = torch.tensor([0.0, 8.0]), torch.tensor([0.0, -8.0])
    res = refine_keypoints(cap, {4: {"foot": (cap.keypoints[4, 2] + up).tolist()},
                                 14: {"foot": (cap.keypoints[14, 2] + down).tolist()}})
    dy = (res.keypoints - cap.keypoints)[:, 2, 1]
    assert dy[6] > 0 > dy[12] and dy[6] > dy[9] > dy[12]
    assert dy[9] == pytest.approx(8 * 0.5 - 8 * 0.5, abs=1e-5)
    # after the last keyframe the correction fades out linearly, (F - f) / (F - 14) of it at frame f, times
    # 1 - the key-point's confidence there (a sure tracker has recovered); without confidences linearly only
    fade = (20 - torch.arange(15, 20)) / 6.0 * (1 - cap.confidence[15:, 2].double())
    assert torch.allclose(dy[15:].double(), -8.0 * fade, atol=1e-5)
    plain = refine_keypoints(cap.keypoints, {14: {"foot": (cap.keypoints[14, 2] + down).tolist()}}, keypoint_names=NAMES)
    assert torch.allclose((plain.keypoints - cap.keypoints)[15:, 2, 1], -8.0 * (20 - torch.arange(15, 20)) / 6.0)
    assert res.recomputed == [1, 2, 3] + list(range(5, 14)) + list(range(15, 20))


def test_plain_keypoints_and_bad_input():
    kp = _capture().keypoints
    res = refine_keypoints(kp, {3: {"head": [1, 2]}}, keypoint_names=NAMES)
    assert res.capture is None and res.confidence is None and res.keypoints[3, 0].tolist() == [1.0, 2.0]
    with pytest.raises(InputError, match="no key-point named 'hnd'.*hand"):
        refine_keypoints(kp, {3: {"hnd": [1, 2]}}, keypoint_names=NAMES)
    with pytest.raises(InputError, match="frame 25 is out of range: the capture has 20 frames"):
        refine_keypoints(kp, {25: {"hand": [1, 2]}}, keypoint_names=NAMES)
    with pytest.raises(InputError, match=r"expected \[x, y\]"):
        refine_keypoints(kp, {3: {"hand": [1]}}, keypoint_names=NAMES)
    with pytest.raises(InputError, match="outside the 64x48 image"):
        refine_keypoints(kp, {3: {"hand": [100, 2]}}, keypoint_names=NAMES, image_size=(64, 48))
    with pytest.raises(InputError, match="keypoint_names: required"):
        refine_keypoints(kp, {3: {"hand": [1, 2]}})
