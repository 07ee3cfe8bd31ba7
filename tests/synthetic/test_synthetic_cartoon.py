"""The synthetic cartoon: articulated (rigid limbs), joints inside the silhouette, deterministic."""
import pytest
import torch

from torchretarget.core.errors import InputError
from torchretarget.synthetic.cartoon import JOINTS, synthetic_cartoon, synthetic_character


def test_shapes_and_determinism():
    a = synthetic_cartoon(n_frames=6, width=96, height=80, seed=2)
    b = synthetic_cartoon(n_frames=6, width=96, height=80, seed=2)
    assert a.images.shape == (6, 4, 80, 96) and a.masks.shape == (6, 80, 96)
    assert a.joints.shape == (6, len(JOINTS), 2)
    assert torch.equal(a.images, b.images) and torch.equal(a.joints, b.joints)
    assert not torch.equal(a.joints, synthetic_cartoon(n_frames=6, width=96, height=80, seed=3).joints)


@pytest.mark.parametrize("motion", ["walk", "wave", "jump"])
def test_limbs_are_rigid_and_joints_inside(motion):
    clip = synthetic_cartoon(n_frames=16, width=160, height=160, motion=motion)
    idx = {n: i for i, n in enumerate(clip.joint_names)}
    for a, b in [("l_shoulder", "l_elbow"), ("l_elbow", "l_hand"), ("r_hip", "r_knee"), ("r_knee", "r_foot")]:
        length = (clip.joints[:, idx[a]] - clip.joints[:, idx[b]]).norm(dim=-1)
        assert float(length.max() - length.min()) < 1e-3
    x = clip.joints[..., 0].round().long().clamp(0, 159)
    y = clip.joints[..., 1].round().long().clamp(0, 159)
    inside = clip.masks[torch.arange(16)[:, None], y, x]
    assert bool(inside.all())
    # the limbs actually move
    assert float((clip.joints - clip.joints[:1]).norm(dim=-1).max()) > 5.0


def test_transparent_alpha_is_coverage():
    clip = synthetic_cartoon(n_frames=2, width=64, height=64, transparent=True)
    alpha = clip.images[:, 3]
    assert float(alpha[~clip.masks].max()) < 0.51 and float(alpha[clip.masks].min()) > 0.49


def test_target_character_shares_joint_names():
    ch = synthetic_character(width=128, height=128)
    assert set(ch.joints) == set(JOINTS)
    assert ch.image.shape == (4, 128, 128)
    assert float(ch.image[3].sum()) > 500


def test_bad_arguments():
    with pytest.raises(InputError, match="n_frames"):
        synthetic_cartoon(n_frames=1)
    with pytest.raises(InputError, match="motion"):
        synthetic_cartoon(n_frames=3, motion="dance")
