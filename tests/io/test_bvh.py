"""The BVH reader: closed-form chains, a naive per-joint FK on the shared files, every shared file, bad input."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from torchretarget.core.errors import InputError
from torchretarget.io.bvh import load_bvh
from conftest import SHARED_DATA, shared_file

BVH_DIR = SHARED_DATA / "motion" / "bvh"

# A root with six channels, one joint with a rotation order of its own, an end site.
CHAIN = """HIERARCHY
ROOT Base
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition {root_order}
\tJOINT Tip
\t{{
\t\tOFFSET 0 0 1
\t\tCHANNELS 3 Zrotation Yrotation Xrotation
\t\tEnd Site
\t\t{{
\t\t\tOFFSET 0 0 2
\t\t}}
\t}}
}}
MOTION
Frames: 2
Frame Time: 0.04
1 2 3 {a} {b} 0 0 0 0
0 0 0 0 0 0 0 90 0
"""


def _write(tmp_path, text, name="clip.bvh", newline="\n"):
    path = tmp_path / name
    path.write_bytes(text.replace("\n", newline).encode())
    return path


def _chain(tmp_path, root_order="Zrotation Xrotation Yrotation", a=90, b=90, **kw):
    return _write(tmp_path, CHAIN.replace("{root_order}", root_order).replace("{a}", str(a)).replace("{b}", str(b))
                  .replace("{{", "{").replace("}}", "}"), **kw)


def test_two_joint_chain_by_hand(tmp_path):
    bvh = load_bvh(_chain(tmp_path))
    assert bvh.names == ("Base", "Tip", "Tip_end")
    assert bvh.parents.tolist() == [-1, 0, 1] and bvh.is_end_site.tolist() == [False, False, True]
    assert bvh.channels[2] == () and bvh.channels[1] == ("Zrotation", "Yrotation", "Xrotation")
    assert bvh.num_frames == 2 and bvh.num_joints == 2 and bvh.fps == pytest.approx(25.0)
    pos = bvh.world_positions()
    # Frame 0: Rz(90) @ Rx(90) turns +z into +x (Rx: z -> -y, Rz: -y -> +x); the root sits at (1, 2, 3).
    np.testing.assert_allclose(pos[0], [[1, 2, 3], [2, 2, 3], [4, 2, 3]], atol=1e-12)
    # Frame 1: the root at rest, Tip turned 90 degrees about y: its end site's (0, 0, 2) goes to (2, 0, 0).
    np.testing.assert_allclose(pos[1], [[0, 0, 0], [0, 0, 1], [2, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(bvh.rest_positions(), [[0, 0, 0], [0, 0, 1], [0, 0, 3]])


@pytest.mark.parametrize("order, expected_tip", [
    ("Zrotation Xrotation Yrotation", [1, 0, 0]),    # Rz Rx: z -> -y -> +x
    ("Xrotation Zrotation Yrotation", [0, -1, 0]),   # Rx Rz: z stays z under Rz, then Rx: z -> -y
    ("Yrotation Xrotation Zrotation", [0, -1, 0]),   # Ry Rx: Rx sends z to -y, Ry keeps -y
    ("Xrotation Yrotation Zrotation", [1, 0, 0]),    # Rx(90) Ry(90) z: Ry z -> x, Rx keeps x
])
def test_rotation_order_is_channel_order(tmp_path, order, expected_tip):
    bvh = load_bvh(_chain(tmp_path, root_order=order))
    tip = bvh.world_positions(0)[0, 1] - [1, 2, 3]
    np.testing.assert_allclose(tip, expected_tip, atol=1e-12)


def test_position_channels_below_the_root_replace_the_offset(tmp_path):
    text = ("HIERARCHY\nROOT A\n{\n OFFSET 0 0 0\n CHANNELS 3 Xrotation Yrotation Zrotation\n JOINT B\n {\n"
            "  OFFSET 5 5 5\n  CHANNELS 4 Zrotation Yposition Xrotation Xposition\n  End Site\n  {\n   OFFSET 1 0 0\n  }\n"
            " }\n}\nMOTION\nFrames: 1\nFrame Time: 0.5\n0 0 0 90 7 0 3\n")
    bvh = load_bvh(_write(tmp_path, text))
    # B's translation: x and y from its channels (3, 7), z from its offset (5); Rz(90) sends the end site's x to y.
    np.testing.assert_allclose(bvh.world_positions()[0], [[0, 0, 0], [3, 7, 5], [3, 8, 5]], atol=1e-12)


def test_crlf_tabs_and_spaces_read_alike(tmp_path):
    a = load_bvh(_chain(tmp_path, name="lf.bvh"))
    b = load_bvh(_chain(tmp_path, name="crlf.bvh", newline="\r\n"))
    c = load_bvh(_write(tmp_path, (tmp_path / "lf.bvh").read_text().replace("\t", "   "), name="spaces.bvh"))
    for other in (b, c):
        assert other.names == a.names
        np.testing.assert_array_equal(other.motion, a.motion)
        np.testing.assert_array_equal(other.world_positions(), a.world_positions())


def test_frames_argument(tmp_path):
    bvh = load_bvh(_chain(tmp_path))
    full = bvh.world_positions()
    np.testing.assert_array_equal(bvh.world_positions(1), full[1:2])
    np.testing.assert_array_equal(bvh.world_positions([1, 0]), full[[1, 0]])
    np.testing.assert_array_equal(bvh.world_positions(slice(1, None)), full[1:])
    with pytest.raises(InputError, match="frames"):
        bvh.world_positions(5)


def _naive_positions(bvh, k):
    """One frame, joint by joint, with scipy's intrinsic Euler angles (upper-case axes) in channel order."""
    values = iter(bvh.motion[k])
    world = {}
    for j, (name, parent, chans) in enumerate(zip(bvh.names, bvh.parents, bvh.channels)):
        t = bvh.offsets[j].copy()
        axes, angles = "", []
        for c in chans:
            v = next(values)
            if c.endswith("position"):
                t["XYZ".index(c[0])] = v
            else:
                axes += c[0]
                angles.append(v)
        r = Rotation.from_euler(axes, angles, degrees=True).as_matrix() if axes else np.eye(3)
        if parent < 0:
            world[j] = (r, t)
        else:
            pr, pt = world[parent]
            world[j] = (pr @ r, pt + pr @ t)
    return np.array([world[j][1] for j in range(len(bvh.names))])


@pytest.mark.parametrize("name, frame", [("cmu-131_01.bvh", 500), ("ad-fair1-dab.bvh", 200)])
def test_shared_file_against_a_naive_loop(name, frame):
    bvh = load_bvh(shared_file("motion", "bvh", name))
    np.testing.assert_allclose(bvh.world_positions(frame)[0], _naive_positions(bvh, frame), atol=1e-9)


def test_shared_cmu_known_joint_by_hand():
    """CMU 131_01, frame 0: LeftHip = root position + Rroot @ (LHipJoint offset + LeftHip offset)."""
    bvh = load_bvh(shared_file("motion", "bvh", "cmu-131_01.bvh"))
    values = bvh.motion[0]
    x, y, z, rz, ry, rx = values[:6]          # Hips: Xposition Yposition Zposition Zrotation Yrotation Xrotation
    assert bvh.channels[0] == ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
    c, s = np.cos(np.deg2rad([rz, ry, rx])), np.sin(np.deg2rad([rz, ry, rx]))
    rot_z = np.array([[c[0], -s[0], 0], [s[0], c[0], 0], [0, 0, 1]])
    rot_y = np.array([[c[1], 0, s[1]], [0, 1, 0], [-s[1], 0, c[1]]])
    rot_x = np.array([[1, 0, 0], [0, c[2], -s[2]], [0, s[2], c[2]]])
    # LHipJoint has a zero offset and its own rotation; LeftHip's offset is turned by it, then by the root.
    lhj = bvh.index("LHipJoint")
    a, b, cc = np.deg2rad(values[6:9])        # LHipJoint: Zrotation Yrotation Xrotation
    r_lhj = Rotation.from_euler("ZYX", [a, b, cc]).as_matrix()
    expected = np.array([x, y, z]) + rot_z @ rot_y @ rot_x @ (bvh.offsets[lhj] + r_lhj @ bvh.offsets[bvh.index("LeftHip")])
    np.testing.assert_allclose(bvh.world_positions(0)[0, bvh.index("LeftHip")], expected, atol=1e-9)


SHARED = {  # file: (joints with channels, joints + end sites, frames, fps)
    "ad-cmu1-jumping_jacks.bvh": (31, 38, 125, 30),
    "ad-fair1-dab.bvh": (27, 34, 339, 30),
    "ad-fair1-jumping.bvh": (27, 34, 654, 120),
    "ad-fair1-wave_hello.bvh": (27, 34, 839, 120),
    "ad-fair1-zombie.bvh": (27, 34, 779, 30),
    "cmu-131_01.bvh": (31, 38, 994, 120),
}


@pytest.mark.parametrize("name", sorted(SHARED))
def test_every_shared_file(name):
    bvh = load_bvh(shared_file("motion", "bvh", name))
    joints, total, frames, fps = SHARED[name]
    assert (bvh.num_joints, len(bvh.names), bvh.num_frames) == (joints, total, frames)
    assert bvh.fps == pytest.approx(fps, rel=2e-3)   # the files write 0.03333 and 0.008342
    assert bvh.motion.shape == (frames, sum(len(c) for c in bvh.channels))
    assert bvh.names[0] == "Hips" and bvh.parents[0] == -1 and (bvh.parents[1:] < np.arange(1, total)).all()
    assert bvh.is_end_site.sum() == 7 and all(n.endswith("_end") for n in np.array(bvh.names)[bvh.is_end_site])
    pos = bvh.world_positions()
    assert pos.shape == (frames, total, 3) and np.isfinite(pos).all()
    # Rigid segments: every bone keeps its rest length in every frame (no joint has position channels but the root).
    bones = np.arange(1, total)
    lengths = np.linalg.norm(pos[:, bones] - pos[:, bvh.parents[bones]], axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(np.linalg.norm(bvh.offsets[bones], axis=-1), lengths.shape),
                               atol=1e-9)


def test_every_shared_file_is_listed():
    if not BVH_DIR.is_dir():
        pytest.skip(f"real data folder {BVH_DIR} is absent")
    assert sorted(p.name for p in BVH_DIR.glob("*.bvh")) == sorted(SHARED)


# -- bad input: InputError naming the file and the line --------------------------------------------

def _bad(tmp_path, text, *patterns):
    path = _write(tmp_path, text, name="bad.bvh")
    with pytest.raises(InputError) as err:
        load_bvh(path)
    msg = str(err.value)
    assert str(path) in msg, msg
    for p in patterns:
        assert p in msg, msg
    return msg


def _good_text():
    return CHAIN.replace("{root_order}", "Zrotation Xrotation Yrotation").replace("{a}", "0").replace("{b}", "0") \
        .replace("{{", "{").replace("}}", "}")


def test_truncated_in_the_motion(tmp_path):
    text = _good_text().rsplit("\n", 2)[0] + "\n"        # the last frame cut off
    _bad(tmp_path, text, "line 19", "truncated", "expected 2 motion lines", "got 1")


def test_truncated_in_the_hierarchy(tmp_path):
    text = "\n".join(_good_text().splitlines()[:9]) + "\n"
    _bad(tmp_path, text, "line 9", "ends early", "expected")


def test_motion_line_with_the_wrong_number_of_values(tmp_path):
    text = _good_text().replace("0 0 0 0 0 0 0 90 0", "0 0 0 0 0 0 0 90")
    _bad(tmp_path, text, "line 20", "expected 9 values", "got '8 values'")


def test_more_frames_than_declared(tmp_path):
    _bad(tmp_path, _good_text() + "0 0 0 0 0 0 0 0 0\n", "line 21", "2 motion lines")


def test_unknown_channel_name(tmp_path):
    text = _good_text().replace("Zrotation Yrotation Xrotation", "Zrotation Yrotation Wrotation")
    _bad(tmp_path, text, "line 9", "'Wrotation'", "channel name of 'Tip'")


def test_channel_count_that_does_not_match_its_names(tmp_path):
    text = _good_text().replace("CHANNELS 3 Zrotation", "CHANNELS 4 Zrotation")
    _bad(tmp_path, text, "line 9", "4 channel names")


def test_missing_frame_time(tmp_path):
    text = _good_text().replace("Frame Time: 0.04\n", "")
    _bad(tmp_path, text, "line 18", "Frame Time")


def test_bad_number_and_bad_frame_time(tmp_path):
    _bad(tmp_path, _good_text().replace("0 0 0 0 0 0 0 90 0", "0 0 0 0 0 x 0 90 0"), "line 20", "'x'")
    _bad(tmp_path, _good_text().replace("Frame Time: 0.04", "Frame Time: 0"), "line 18", "positive Frame Time")
    _bad(tmp_path, _good_text().replace("OFFSET 0 0 1", "OFFSET 0 nan 1"), "line 8", "finite")


def test_not_a_bvh_and_missing_file(tmp_path):
    _bad(tmp_path, "hello\n", "line 1", "HIERARCHY")
    with pytest.raises(InputError, match="no such BVH file"):
        load_bvh(tmp_path / "absent.bvh")


def test_zero_frames_a_byte_order_mark_and_blank_lines(tmp_path):
    text = _good_text().replace("Frames: 2", "Frames: 0").rsplit("Frame Time: 0.04\n", 1)[0] + "Frame Time: 0.04\n"
    bvh = load_bvh(_write(tmp_path, "\ufeff" + text.replace("MOTION\n", "\n\nMOTION\n")))
    assert bvh.num_frames == 0 and bvh.motion.shape == (0, 9) and bvh.world_positions().shape == (0, 3, 3)
    np.testing.assert_allclose(bvh.rest_positions(), [[0, 0, 0], [0, 0, 1], [0, 0, 3]])
