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
