"""Projection of 3D joint motion onto a drawing's plane: closed forms."""
import math

import numpy as np
import pytest
import torch

from torchretarget.core.errors import InputError
from torchretarget.mocap.projection import (body_frames, choose_plane, detect_up, hip_height_scale,
                                            project_motion)

UP = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
# a drawn arm: root (100, 100), shoulder 50 px above, hand 40 px to the right of it
REST = torch.tensor([[100.0, 100.0], [100.0, 50.0], [140.0, 50.0]], dtype=torch.float64)
PARENTS, SOURCE = [-1, 0, 1], [0, 1, 2]


def arm(hand: np.ndarray, root=None) -> torch.Tensor:
    """(F, 3, 3): root at the origin (or ``root``), shoulder 1 above it, the hand at ``hand`` (F, 3)."""
    F = hand.shape[0]
    P = np.zeros((F, 3, 3))
    P[:, 1] = [0, 1, 0]
    P[:, 2] = hand
    if root is not None:
        P += root[:, None]
    return torch.from_numpy(P)


def run(P, **kw):
    kw.setdefault("planes", ["frontal"] * 3)
    kw.setdefault("scale", 100.0)
    return project_motion(P, REST, PARENTS, SOURCE, up=UP, **kw)


@pytest.mark.parametrize("reference", ["first_frame", "absolute"])
def test_motion_in_the_plane_is_kept(reference):
    phi = np.linspace(0, 2.0, 9)  # the hand circles the shoulder in the frontal (x, y) plane
    P = arm(np.stack([np.cos(phi), 1 + np.sin(phi), np.zeros_like(phi)], 1))
    out = run(P, reference=reference)
    expect = REST[1] + 40 * torch.from_numpy(np.stack([np.cos(phi), -np.sin(phi)], 1))  # y down
    assert torch.allclose(out.handles[:, 2], expect, atol=1e-9)
    assert torch.allclose(out.handles[:, :2], REST[:2].expand(9, 2, 2), atol=1e-9)
    assert not bool(out.held.any())


def test_motion_along_the_normal_vanishes():
    z = np.linspace(0, 3, 7)  # the hand and the whole body slide along the frontal plane's normal
    P = arm(np.stack([np.ones_like(z), np.ones_like(z), z], 1), root=np.stack([0 * z, 0 * z, z], 1))
    out = run(P)
    assert torch.allclose(out.handles, REST.expand(7, 3, 2), atol=1e-9)
    # the same motion in the sagittal plane moves the root by scale * z to the right
    out = run(P, planes=["sagittal"] * 3)
    assert torch.allclose(out.handles[:, 0, 0] - 100, torch.from_numpy(100 * z), atol=1e-9)


def _tilt_out():
    """The hand rises 30 degrees in the plane, then turns out of it until it points along the normal."""
    a = np.linspace(0, math.radians(30), 4)
    inplane = np.stack([np.cos(a), 1 + np.sin(a), 0 * a], 1)
    t = np.linspace(0, math.pi / 2, 7)[1:]
    c, s = math.cos(a[-1]), math.sin(a[-1])
    out = np.stack([c * np.cos(t), 1 + s * np.cos(t), np.sin(t)], 1)
    return arm(np.concatenate([inplane, out])), np.concatenate([np.ones(4), np.cos(t)])


def test_normal_bone_shrinks_to_zero_with_foreshortening():
    P, ratio = _tilt_out()
    out = run(P, foreshortening=True, min_length=0.0)
    length = (out.handles[:, 2] - out.handles[:, 1]).norm(dim=-1)
    assert torch.allclose(length, 40 * torch.from_numpy(ratio), atol=1e-9)
    assert float(length[-1]) < 1e-9
    assert torch.allclose(out.length_ratio[:, 2], torch.from_numpy(ratio), atol=1e-9)
    # min_length keeps a stub
    out = run(P, foreshortening=True, min_length=0.25)
    assert float((out.handles[-1, 2] - out.handles[-1, 1]).norm()) == pytest.approx(10.0)


def test_normal_bone_holds_its_last_direction_without_foreshortening():
    P, ratio = _tilt_out()
    out = run(P, hold_below=0.1)
    d = out.handles[:, 2] - out.handles[:, 1]
    assert torch.allclose(d.norm(dim=-1), torch.full((P.shape[0],), 40.0, dtype=torch.float64), atol=1e-9)
    # while projected the direction is the in-plane one (30 degrees up); held once the ratio drops under 0.1
    up30 = torch.tensor([math.cos(math.radians(30)), -math.sin(math.radians(30))], dtype=torch.float64)
    assert torch.allclose(d[3:] / 40, up30.expand(P.shape[0] - 3, 2), atol=1e-9)
    assert out.held[:, 2].tolist() == (ratio < 0.1).tolist()
    assert bool(out.held[-1, 2])


def test_bone_lengths_kept_without_foreshortening():
    g = np.random.default_rng(3)
    P = torch.from_numpy(g.normal(size=(20, 3, 3)))
    for plane in ("frontal", "sagittal", "pca"):
        out = run(P, planes=[plane] * 3, reference="absolute")
        for k in (1, 2):
            L = (out.handles[:, k] - out.handles[:, PARENTS[k]]).norm(dim=-1)
            assert torch.allclose(L, (REST[k] - REST[PARENTS[k]]).norm().expand(20), atol=1e-9)


def test_ground_clamp_lifts_sinking_frames_only():
    h = np.array([0.0, -0.2, -0.5, 0.3, 0.0])  # the body drops below its first frame, then jumps
    P = arm(np.tile([1.0, 1.0, 0.0], (5, 1)), root=np.stack([0 * h, h, 0 * h], 1))
    free = run(P, ground=False)
    assert torch.allclose(free.handles[:, 0, 1], torch.from_numpy(100 - 100 * h), atol=1e-9)
    out = run(P)
    low = out.handles[..., 1].amax(1)
    assert bool((low <= low[0] + 1e-9).all())
    assert torch.allclose(out.handles[:, 0, 1], torch.from_numpy(100 - 100 * np.maximum(h, 0)), atol=1e-9)
    assert out.lift.tolist() == pytest.approx([0, 20, 50, 0, 0])


def test_rest_reference_turns_by_the_rotation_since_rest():
    # rest: the hand straight out (x); the clip holds it 90 degrees down: the drawn hand turns 90 degrees
    rest = torch.tensor([[0, 0, 0], [0, 1, 0], [1, 1, 0]], dtype=torch.float64)
    P = arm(np.tile([0.0, 0.0, 0.0], (2, 1)))
    out = run(P, reference="rest", rest_positions=rest)
    assert torch.allclose(out.handles[:, 2], torch.tensor([100.0, 90.0], dtype=torch.float64).expand(2, 2),
                          atol=1e-9)
    first = run(P, reference="first_frame")  # relative to frame 0: the drawing as drawn
    assert torch.allclose(first.handles, REST.expand(2, 3, 2), atol=1e-9)
    with pytest.raises(InputError, match="rest_positions"):
        run(P, reference="rest")


def test_unmapped_joint_turns_with_its_parent():
    phi = np.linspace(0, 1.0, 4)
    P = arm(np.stack([np.cos(phi), 1 + np.sin(phi), 0 * phi], 1))
    rest = torch.cat([REST, torch.tensor([[140.0, 30.0]], dtype=torch.float64)])  # a finger above the hand
    out = project_motion(P, rest, PARENTS + [2], SOURCE + [-1], planes=["frontal"] * 4, up=UP, scale=100.0)
    finger = out.handles[:, 3] - out.handles[:, 2]
    c, s = np.cos(-phi), np.sin(-phi)  # the hand's bone turns by -phi in the image
    expect = torch.from_numpy(np.stack([-20 * -s, 20 * -c], 1))  # (0, -20) rotated by -phi
    assert torch.allclose(finger, expect, atol=1e-9)


def test_pca_keeps_the_plane_of_the_motion():
    phi = np.linspace(-0.8, 0.8, 11)
    swing_forward = arm(np.stack([0 * phi, 1 - np.cos(phi), np.sin(phi)], 1))
    swing_side = arm(np.stack([np.sin(phi), 1 - np.cos(phi), 0 * phi], 1))
    assert run(swing_forward, planes=["pca"] * 3).planes == ["sagittal"] * 3
    assert run(swing_side, planes=["pca"] * 3).planes == ["frontal"] * 3
    # per group: the root's group keeps its own plane
    out = run(swing_forward, planes=["frontal", "pca", "pca"], groups=[0, 1, 1])
    assert out.planes == ["frontal", "sagittal", "sagittal"]
    assert choose_plane(torch.tensor([[[1.0, 0, 0]], [[-1.0, 0, 0]]])) == "frontal"
    # the skeleton's shape is not motion: hands far apart sideways, swinging a little forward -> sagittal
    t = torch.linspace(0, 6.28, 20, dtype=torch.float64)
    hands = torch.stack([torch.stack([torch.full_like(t, s), torch.zeros_like(t), 0.2 * torch.sin(t)], -1)
                         for s in (-1.0, 1.0)], 1)  # (F, 2, 3)
    assert choose_plane(hands) == "sagittal"


def test_body_frames_remove_the_heading():
    g = np.random.default_rng(0)
    P = torch.from_numpy(g.normal(size=(1, 5, 3))).repeat(4, 1, 1)
    yaw = torch.tensor([0.0, 0.5, 1.5, 3.0], dtype=torch.float64)
    R = torch.zeros(4, 3, 3, dtype=torch.float64)
    R[:, 0, 0], R[:, 0, 2], R[:, 1, 1], R[:, 2, 0], R[:, 2, 2] = yaw.cos(), yaw.sin(), 1, -yaw.sin(), yaw.cos()
    Q = torch.einsum("fij,fkj->fki", R, P)
    B = body_frames(Q, UP, left=[1], right=[2])
    local = torch.einsum("fij,fkj->fki", B, Q)
    assert torch.allclose(local, local[:1].expand_as(local), atol=1e-9)
    # rows: left (right -> left joint), up, forward = left x up
    assert torch.allclose(torch.linalg.det(B), torch.ones(4, dtype=torch.float64))
    fixed = body_frames(Q, UP, left=[1], right=[2], facing="first_frame")
    assert torch.allclose(fixed, fixed[:1].expand_as(fixed))


def test_detect_up_and_hip_height_scale():
    rest = torch.tensor([[0, 0, 1.0], [0.2, 0, 0], [-0.2, 0, 0]], dtype=torch.float64)
    assert detect_up(rest, 0, [1, 2]) == "+z"
    # drawing: root 60 px above its feet; BVH: root 1.5 above its lowest foot -> 40 px per unit
    char = torch.tensor([[50.0, 40.0], [40.0, 100.0], [60.0, 90.0]], dtype=torch.float64)
    P0 = torch.tensor([[0, 1.5, 0], [0.1, 0.0, 0], [-0.1, 0.2, 0]], dtype=torch.float64)
    assert hip_height_scale(char, [-1, 0, 0], P0, [0, 1, 2], UP) == pytest.approx(40.0)


def test_bad_input_names_the_argument():
    P = arm(np.zeros((2, 3)))
    with pytest.raises(InputError, match="planes"):
        run(P, planes=["top"] * 3)
    with pytest.raises(InputError, match="source"):
        project_motion(P, REST, PARENTS, [0, 1, 7], planes=["frontal"] * 3, up=UP, scale=1.0)
    with pytest.raises(InputError, match="one root"):
        project_motion(P, REST, [-1, -1, 1], SOURCE, planes=["frontal"] * 3, up=UP, scale=1.0)
