"""Motion mapping: displacement and skeleton-aware (bones turn like the source's and keep their length)."""
import math

import numpy as np
import pytest
import torch

from torchretarget.core.errors import InputError
from torchretarget.mesh2d.motion import (bone_report, chain_reach, map_motion, map_skeleton_motion,
                                         skeleton_parents)


def _rot(th):
    return torch.tensor([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]], dtype=torch.float64)


def _arm(F=6, stretch_src=None):
    """Source: a 3-joint arm (root, elbow, hand) whose bones turn and change length over F frames."""
    rest = torch.tensor([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]], dtype=torch.float64)
    out = []
    for f in range(F):
        a1, a2 = 0.3 * f, -0.2 * f
        l1 = 10.0 * (1 + (stretch_src or 0.0) * f)
        root = torch.tensor([2.0 * f, -1.0 * f], dtype=torch.float64)
        e = root + l1 * torch.tensor([math.cos(a1), math.sin(a1)], dtype=torch.float64)
        h = e + 10.0 * torch.tensor([math.cos(a1 + a2), math.sin(a1 + a2)], dtype=torch.float64)
        out.append(torch.stack([root, e, h]))
    return rest, torch.stack(out)


def test_skeleton_mapping_keeps_lengths_and_turns_bones():
    _, src = _arm(stretch_src=0.1)  # the source's upper arm grows by 10 % a frame (a tracking error, say)
    tgt = torch.tensor([[50.0, 50.0], [50.0, 80.0], [65.0, 80.0]], dtype=torch.float64)  # other proportions
    out = map_skeleton_motion(src, tgt, [-1, 0, 1], scale=2.0)
    assert torch.allclose(out[0], tgt)
    # the root follows the scaled displacement
    assert torch.allclose(out[:, 0], tgt[0] + 2.0 * (src[:, 0] - src[0, 0]))
    for i, p in ((1, 0), (2, 1)):
        tb, sb = out[:, i] - out[:, p], src[:, i] - src[:, p]
        assert torch.allclose(tb.norm(dim=-1), (tgt[i] - tgt[p]).norm().expand(6), atol=1e-12)
        turn_t = torch.atan2(tb[:, 1], tb[:, 0]) - torch.atan2(tb[0, 1], tb[0, 0])
        turn_s = torch.atan2(sb[:, 1], sb[:, 0]) - torch.atan2(sb[0, 1], sb[0, 0])
        d = turn_t - turn_s
        assert torch.allclose(torch.atan2(torch.sin(d), torch.cos(d)), torch.zeros(6, dtype=torch.float64), atol=1e-12)
    rep = bone_report(out, [-1, 0, 1], src)
    assert rep["bone_length_ratio_min"] == pytest.approx(1.0) and rep["bone_length_ratio_max"] == pytest.approx(1.0)
    assert rep["bone_angle_error_deg_max"] < 1e-9
    # the displacement mapping stretches the same bones (what the skeleton mapping fixes)
    disp = bone_report(map_motion(src, tgt, scale=2.0), [-1, 0, 1], src)
    assert disp["bone_length_ratio_max"] > 1.2


def test_stretch_follows_the_source_clamped():
    _, src = _arm(stretch_src=0.1)  # upper arm length ratio 1.0, 1.1, ..., 1.5
    tgt = torch.tensor([[0.0, 0.0], [0.0, 30.0], [0.0, 45.0]], dtype=torch.float64)
    out = map_skeleton_motion(src, tgt, [-1, 0, 1], scale=1.0, stretch=(0.8, 1.25))
    ratio = (out[:, 1] - out[:, 0]).norm(dim=-1) / 30.0
    expected = torch.clamp(1 + 0.1 * torch.arange(6, dtype=torch.float64), 0.8, 1.25)
    assert torch.allclose(ratio, expected, atol=1e-12)
    assert torch.allclose((out[:, 2] - out[:, 1]).norm(dim=-1), torch.full((6,), 15.0, dtype=torch.float64))
    with pytest.raises(InputError, match="stretch"):
        map_skeleton_motion(src, tgt, [-1, 0, 1], stretch=(1.2, 2.0))


def test_rigid_source_motion_moves_target_rigidly():
    rest, _ = _arm()
    R = _rot(0.8)
    src = torch.stack([rest, rest @ R.T + torch.tensor([3.0, 4.0], dtype=torch.float64)])
    tgt = torch.tensor([[0.0, 0.0], [0.0, 12.0], [5.0, 20.0]], dtype=torch.float64)
    out = map_skeleton_motion(src, tgt, [-1, 0, 1], scale=1.0)
    # the root moved by (3, 4); every bone turned by 0.8 about its parent
    expected = (tgt - tgt[0]) @ R.T + tgt[0] + torch.tensor([3.0, 4.0], dtype=torch.float64)
    assert torch.allclose(out[1], expected, atol=1e-12)


def test_skeleton_parents_skip_unmarked_joints_and_coincident_roots():
    parents = {"root": None, "hip": "root", "torso": "hip", "neck": "torso", "knee": "root", "foot": "knee"}
    positions = {"root": (0, 0), "hip": (0, 0), "torso": (0, -10), "neck": (0, -20), "knee": (3, 10),
                 "foot": (3, 20)}
    names = ["neck", "hip", "foot"]
    # the foot's ancestors knee and root are not marked; root lies on the hip, so the hip is its parent
    assert skeleton_parents(names, parents, positions) == [1, -1, 1]
    assert skeleton_parents(names, parents) == [1, -1, -1]  # without positions the root is not recognised
    reach = chain_reach(names, parents, positions)
    assert reach[1] is None
    assert reach[0] == pytest.approx(1.0)  # hip -> torso -> neck is straight
    assert reach[2] == pytest.approx((math.hypot(3, 10) + 10) / math.hypot(3, 20))
    with pytest.raises(InputError, match="'elbow'"):
        skeleton_parents(["elbow"], parents)
    with pytest.raises(InputError, match="cycle"):
        skeleton_parents(["a"], {"a": "b", "b": "c", "c": "b"})


def test_spanning_bone_follows_the_source_length_within_reach():
    # hip -> foot spans the knee: it may shorten (the knee bends) down to COMPOSITE_MIN_RATIO, and lengthen
    # at most to the straight leg
    from torchretarget.mesh2d.motion import COMPOSITE_MIN_RATIO
    src = torch.tensor([[[0.0, 0.0], [0.0, 20.0]], [[0.0, 0.0], [0.0, 16.0]], [[0.0, 0.0], [0.0, 2.0]],
                        [[0.0, 0.0], [0.0, 40.0]]], dtype=torch.float64)
    tgt = torch.tensor([[0.0, 0.0], [0.0, 20.0]], dtype=torch.float64)
    out = map_skeleton_motion(src, tgt, [-1, 0], scale=1.0, reach=[None, 1.1])
    assert np.allclose(out[:, 1, 1].numpy(), [20.0, 16.0, 20.0 * COMPOSITE_MIN_RATIO, 22.0])
    rep = bone_report(out, [-1, 0], spanning=[False, True])
    assert "bone_length_ratio_min" not in rep and rep["chain_length_ratio_max"] == pytest.approx(1.1)


def test_bad_parents():
    _, src = _arm()
    tgt = src[0]
    with pytest.raises(InputError, match="parents"):
        map_skeleton_motion(src, tgt, [-1, 0])
    with pytest.raises(InputError, match="parents"):
        map_skeleton_motion(src, tgt, [1, 2, 0])  # a cycle, no root
    with pytest.raises(InputError, match="parents"):
        map_skeleton_motion(src, tgt, [-1, 1, 1])  # its own parent


def test_harness_clip_with_tracking_noise_keeps_target_bones(shared_data):
    """A tracked clip of a known motion (the harness's joint paths plus seeded tracking noise of 2 % of
    the character's height) mapped onto another character: the displacement mapping stretches bones far
    beyond 5 %, the skeleton mapping keeps them, and its bone angles follow the true motion."""
    from conftest import shared_file
    from torchretarget.io.characters import read_animated_drawing
    from torchretarget.synthetic.joint_motion import swing_skeleton
    src_ch = read_animated_drawing(shared_file("characters", "animated-drawings", "char1"))
    tgt_ch = read_animated_drawing(shared_file("characters", "animated-drawings", "char3"))
    names = [n for n in src_ch.joints if n in tgt_ch.joints]
    truth = swing_skeleton(src_ch.joints, src_ch.parents, n_frames=48, motion="large", seed=3)
    truth = truth[:, [list(src_ch.joints).index(n) for n in names]]
    height = float(truth[0, :, 1].max() - truth[0, :, 1].min())
    g = torch.Generator().manual_seed(0)
    tracked = truth + 0.02 * height * torch.randn(truth.shape, generator=g, dtype=torch.float64)
    tracked[0] = truth[0]  # key-points are marked by hand on frame 0
    tgt = torch.tensor([tgt_ch.joints[n] for n in names], dtype=torch.float64)
    parents = skeleton_parents(names, tgt_ch.parents, tgt_ch.joints)
    disp = bone_report(map_motion(tracked, tgt), parents)
    assert disp["bone_length_ratio_max"] > 1.05 or disp["bone_length_ratio_min"] < 0.95
    mapped = map_skeleton_motion(tracked, tgt, parents)
    rep = bone_report(mapped, parents, truth)
    assert 0.95 <= rep["bone_length_ratio_min"] and rep["bone_length_ratio_max"] <= 1.05
    # the bones' angles follow the true motion up to the tracking noise (~2 % of height over bones of
    # ~15 % of it: a few degrees)
    assert rep["bone_angle_error_deg_mean"] < 10.0
    exact = bone_report(map_skeleton_motion(truth, tgt, parents), parents, truth)
    assert exact["bone_angle_error_deg_max"] < 1e-9
