"""Joint swings: rest pose at frame 0, bone lengths kept, closed loop, bad skeletons refused."""
import math

import pytest
import torch

from torchretarget.core.errors import InputError
from torchretarget.synthetic.joint_motion import skeleton_order, swing_skeleton

JOINTS = {"root": (50.0, 60.0), "hip": (50.0, 60.0), "neck": (50.0, 20.0), "hand": (80.0, 30.0),
          "knee": (45.0, 85.0), "foot": (45.0, 110.0)}
PARENTS = {"root": None, "hip": "root", "neck": "hip", "hand": "neck", "knee": "root", "foot": "knee"}


@pytest.mark.parametrize("motion", ["moderate", "large"])
def test_rest_pose_first_bones_kept_loop_closes(motion):
    paths = swing_skeleton(JOINTS, PARENTS, n_frames=40, motion=motion, seed=3)
    assert paths.shape == (40, 6, 2)
    rest = torch.tensor(list(JOINTS.values()), dtype=torch.float64)
    assert torch.allclose(paths[0], rest, atol=1e-12)
    names = list(JOINTS)
    for name, parent in PARENTS.items():
        if parent is None:
            continue
        i, j = names.index(name), names.index(parent)
        length = (paths[:, i] - paths[:, j]).norm(dim=-1)
        assert torch.allclose(length, length[0].expand_as(length), atol=1e-9)
    # the loop closes: the step from the last frame back to frame 0 is like any other step
    steps = (paths[1:] - paths[:-1]).norm(dim=-1).max()
    assert (paths[-1] - paths[0]).norm(dim=-1).max() <= 1.5 * steps
    assert steps > 0.1  # it moves


def test_large_moves_more_and_seed_reproducible():
    a = swing_skeleton(JOINTS, PARENTS, motion="moderate", seed=1)
    b = swing_skeleton(JOINTS, PARENTS, motion="large", seed=1)
    assert (b - b[0]).norm(dim=-1).mean() > (a - a[0]).norm(dim=-1).mean()
    assert torch.equal(a, swing_skeleton(JOINTS, PARENTS, motion="moderate", seed=1))
    assert not torch.equal(a, swing_skeleton(JOINTS, PARENTS, motion="moderate", seed=2))


def test_single_bone_rotates_about_parent():
    paths = swing_skeleton({"a": (0.0, 0.0), "b": (10.0, 0.0)}, {"a": None, "b": "a"}, n_frames=8,
                           amplitude=0.5)
    rel = paths[:, 1] - paths[:, 0]
    assert torch.allclose(rel.norm(dim=-1), torch.full((8,), 10.0, dtype=torch.float64))
    assert rel[:, 1].abs().max() > 10 * math.sin(0.1)


def test_bad_skeletons():
    with pytest.raises(InputError, match="'ghost'"):
        skeleton_order({"a": None, "b": "ghost"})
    with pytest.raises(InputError, match="cycle"):
        skeleton_order({"a": "b", "b": "a"})
    with pytest.raises(InputError, match="motion"):
        swing_skeleton(JOINTS, PARENTS, motion="wild")


def test_moderate_limbs_open_away_from_the_body():
    # arms hanging down beside the trunk (x = 0): "moderate" turns each arm one way only, away from the
    # trunk (left arm towards +x, right arm towards -x); relative to the shoulder bone the turn is the
    # shoulder's own angle (positive turns +x towards +y, so a downward bone turns towards -x)
    joints = {"root": (0.0, 0.0), "neck": (0.0, -50.0), "head": (0.0, -70.0),
              "ls": (5.0, -45.0), "le": (5.0, -25.0), "lh": (5.0, -5.0),
              "rs": (-5.0, -45.0), "re": (-5.0, -25.0), "rh": (-5.0, -5.0),
              "lk": (5.0, 25.0), "lf": (5.0, 50.0), "rk": (-5.0, 25.0), "rf": (-5.0, 50.0)}
    parents = {"root": None, "neck": "root", "head": "neck", "ls": "neck", "le": "ls", "lh": "le",
               "rs": "neck", "re": "rs", "rh": "re", "lk": "root", "lf": "lk", "rk": "root", "rf": "rk"}
    names = list(joints)
    both_ways = 0
    for seed in range(4):
        for motion in ("moderate", "crossing"):
            p = swing_skeleton(joints, parents, n_frames=32, motion=motion, seed=seed)

            def rel(s, e):
                a = p[:, names.index(s)] - p[:, names.index("neck")]
                b = p[:, names.index(e)] - p[:, names.index(s)]
                turn = torch.atan2(b[:, 1], b[:, 0]) - torch.atan2(a[:, 1], a[:, 0])
                return torch.remainder(turn - turn[0] + math.pi, 2 * math.pi) - math.pi

            left, right = rel("ls", "le"), rel("rs", "re")
            if motion == "crossing":  # the pre-calibration swings: both ways, into the body too
                both_ways += int(float(left.max()) > 0.05 and float(left.min()) < -0.05)
                continue
            assert float(left.max()) <= 1e-9 and float(left.min()) < -0.25
            assert float(right.min()) >= -1e-9 and float(right.max()) > 0.25
    assert both_ways >= 1
