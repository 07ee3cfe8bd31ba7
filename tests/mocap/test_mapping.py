"""Automatic BVH -> drawn-character joint mapping: names, synonyms, topology, overrides; every shared clip
onto every AnimatedDrawings character (char1's table written out; six arms; four legs)."""
import dataclasses
import functools
import re

import numpy as np
import pytest

from conftest import SHARED_DATA, shared_file
from torchretarget.core.errors import InputError
from torchretarget.io.bvh import load_bvh
from torchretarget.io.characters import read_animated_drawing
from torchretarget.mocap import JointMapping, body_axes, load_joint_overrides, map_joints, parse_joint_name

CHARS = SHARED_DATA / "characters" / "animated-drawings"
CLIPS = ["ad-cmu1-jumping_jacks.bvh", "ad-fair1-dab.bvh", "ad-fair1-jumping.bvh", "ad-fair1-wave_hello.bvh",
         "ad-fair1-zombie.bvh", "cmu-131_01.bvh"]

# AnimatedDrawings' char_cfg.yaml skeleton (char1..char4 share it); its joints' parents.
HUMAN = {"root": None, "hip": "root", "torso": "hip", "neck": "torso",
         "right_shoulder": "torso", "right_elbow": "right_shoulder", "right_hand": "right_elbow",
         "left_shoulder": "torso", "left_elbow": "left_shoulder", "left_hand": "left_elbow",
         "right_hip": "root", "right_knee": "right_hip", "right_foot": "right_knee",
         "left_hip": "root", "left_knee": "left_hip", "left_foot": "left_knee"}

CHAR1_FAIR1 = {  # character joint: (BVH joint, how); the arm's top is RightArm, not the clavicle RightShoulder
    "root": ("Hips", "topology"), "hip": ("Hips", "name"), "torso": ("Spine3", "synonym"), "neck": ("Head", "synonym"),
    "right_shoulder": ("RightArm", "synonym"), "right_elbow": ("RightForeArm", "synonym"),
    "right_hand": ("RightHand", "name"),
    "left_shoulder": ("LeftArm", "synonym"), "left_elbow": ("LeftForeArm", "synonym"), "left_hand": ("LeftHand", "name"),
    "right_hip": ("RightUpLeg", "synonym"), "right_knee": ("RightLeg", "synonym"), "right_foot": ("RightFoot", "name"),
    "left_hip": ("LeftUpLeg", "synonym"), "left_knee": ("LeftLeg", "synonym"), "left_foot": ("LeftFoot", "name"),
}
CHAR1_CMU = {  # CMU's RightShoulder *is* the arm's top (RightCollar is the clavicle); RightHip the thigh's
    "root": "Hips", "hip": "Hips", "torso": "Chest2", "neck": "Head",
    "right_shoulder": "RightShoulder", "right_elbow": "RightElbow", "right_hand": "RightWrist",
    "left_shoulder": "LeftShoulder", "left_elbow": "LeftElbow", "left_hand": "LeftWrist",
    "right_hip": "RightHip", "right_knee": "RightKnee", "right_foot": "RightAnkle",
    "left_hip": "LeftHip", "left_knee": "LeftKnee", "left_foot": "LeftAnkle",
}


def _character(name):
    folder = CHARS / name
    if not folder.is_dir():
        pytest.skip(f"real data folder {folder} is absent")
    ch = read_animated_drawing(folder)
    return list(ch.joints), ch.parents, ch.joints


def _clip(name):
    return _read_clip(shared_file("motion", "bvh", name))


@functools.lru_cache(maxsize=None)
def _read_clip(path):
    return load_bvh(path)  # a BVHMotion is read-only: the tests share one per file


# -- names -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("name, side, part", [
    ("LeftUpLeg", "L", "thigh"), ("l_hip", "L", "thigh"), ("thigh.R", "R", "thigh"), ("RightHip", "R", "thigh"),
    ("RightLeg", "R", "knee"), ("shin_l", "L", "knee"), ("calf.R", "R", "knee"), ("LeftKnee", "L", "knee"),
    ("RightFoot", "R", "ankle"), ("L_Ankle", "L", "ankle"), ("mixamorig:LeftArm", "L", "shoulder"),
    ("upperarm_r", "R", "shoulder"), ("rShldr", "R", "shoulder"), ("RightForeArm", "R", "elbow"),
    ("LowerArm.L", "L", "elbow"), ("lhand", "L", "wrist"), ("RightWrist", "R", "wrist"),
    ("LeftCollar", "L", "clavicle"), ("clavicle_l", "L", "clavicle"), ("Hips", None, "pelvis"),
    ("hip", None, "pelvis"), ("Spine3", None, "spine"), ("Chest2", None, "chest"), ("torso", None, "chest"),
    ("lowerneck", None, "neck"), ("Head", None, "head"), ("RightHandThumb1", "R", None), ("LFingers", "L", None),
    ("RightHandEnd", "R", None), ("left_shoulder3", "L", "shoulder"), ("right_hip_b", "R", "thigh"),
    ("LeftToeBase", "L", "toe"), ("Bip01 L UpperArm", "L", "shoulder"), ("lowerback", None, "spine"),
])
def test_names(name, side, part):
    parsed = parse_joint_name(name)
    assert (parsed.side, parsed.part) == (side, part), parsed


def test_name_variants():
    assert parse_joint_name("left_shoulder3").variant == "3"
    assert parse_joint_name("right_hip_b").variant == "b"
    assert parse_joint_name("Spine3").variant == "3"
    # "front"/"back" mark a limb's variant, but "back" is the trunk's word in "lower_back"
    assert parse_joint_name("hip_back_l")[:2] == ("L", "thigh") and parse_joint_name("hip_back_l").variant == "back"
    assert parse_joint_name("knee_front_R")[:2] == ("R", "knee") and parse_joint_name("knee_front_R").variant == "front"
    assert parse_joint_name("Lower_Back")[1:3] == ("spine", "lowerback")


# -- synthetic skeletons ---------------------------------------------------------------------------

# A Y-up T-pose facing +z (the toes point +z), so the character's left is +x.
BODY = [  # (name, parent, offset)
    ("pelvis", None, (0, 0, 0)),
    ("spine_01", "pelvis", (0, 2, 0)), ("spine_02", "spine_01", (0, 2, 0)),
    ("neck_01", "spine_02", (0, 2, 0)), ("head", "neck_01", (0, 1, 0)),
    ("clavicle_l", "spine_02", (1, 1.5, 0)), ("upperarm_l", "clavicle_l", (1, 0, 0)),
    ("lowerarm_l", "upperarm_l", (3, 0, 0)), ("hand_l", "lowerarm_l", (3, 0, 0)),
    ("clavicle_r", "spine_02", (-1, 1.5, 0)), ("upperarm_r", "clavicle_r", (-1, 0, 0)),
    ("lowerarm_r", "upperarm_r", (-3, 0, 0)), ("hand_r", "lowerarm_r", (-3, 0, 0)),
    ("l_hip", "pelvis", (1, -0.5, 0)), ("l_knee", "l_hip", (0, -4, 0)), ("l_ankle", "l_knee", (0, -4, 0)),
    ("l_toe", "l_ankle", (0, -1, 1.5)),
    ("thigh.R", "pelvis", (-1, -0.5, 0)), ("shin.R", "thigh.R", (0, -4, 0)), ("foot.R", "shin.R", (0, -4, 0)),
    ("toe.R", "foot.R", (0, -1, 1.5)),
]
BODY_FOR_CHAR1 = {"root": "pelvis", "hip": "pelvis", "torso": "spine_02", "neck": "head",
                  "right_shoulder": "upperarm_r", "right_elbow": "lowerarm_r", "right_hand": "hand_r",
                  "left_shoulder": "upperarm_l", "left_elbow": "lowerarm_l", "left_hand": "hand_l",
                  "right_hip": "thigh.R", "right_knee": "shin.R", "right_foot": "foot.R",
                  "left_hip": "l_hip", "left_knee": "l_knee", "left_foot": "l_ankle"}


def _bvh_file(tmp_path, joints, name="synthetic.bvh"):
    """A one-frame BVH of ``joints`` (name, parent, offset), three rotation channels each, an end site per leaf."""
    kids = {n: [c for c, p, _ in joints if p == n] for n, _, _ in joints}
    offsets = {n: o for n, _, o in joints}
    lines = ["HIERARCHY"]

    def write(n, depth, root=False):
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if root else 'JOINT'} {n}")
        lines.append(pad + "{")
        lines.append(f"{pad}  OFFSET {' '.join(str(float(v)) for v in offsets[n])}")
        lines.append(f"{pad}  CHANNELS {'6 Xposition Yposition Zposition ' if root else '3 '}Zrotation Xrotation Yrotation")
        for c in kids[n]:
            write(c, depth + 1)
        if not kids[n]:
            lines.extend([f"{pad}  End Site", pad + "  {", f"{pad}    OFFSET 0 0.5 0", pad + "  }"])
        lines.append(pad + "}")

    write(joints[0][0], 0, root=True)
    lines += ["MOTION", "Frames: 1", "Frame Time: 0.0333333", " ".join(["0"] * (3 + 3 * len(joints)))]
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return load_bvh(path)


def test_unusual_names_by_synonym(tmp_path):
    m = map_joints(_bvh_file(tmp_path, BODY), list(HUMAN), HUMAN)
    assert m.joints == BODY_FOR_CHAR1
    assert m.reasons["left_hip"] == "name"            # l_hip reads as left_hip
    assert m.reasons["right_hip"] == "synonym"        # thigh.R
    assert m.reasons["left_elbow"] == "synonym"       # lowerarm_l
    assert m.reasons["torso"] == "synonym"            # spine_02, found as the chest (where the arms branch)


def test_twist_joints_are_passed_over(tmp_path):
    """Helper joints halfway along the upper arm and the forearm (as game rigs have) take no part."""
    joints = []
    for n, p, o in BODY:
        if n == "lowerarm_l":
            joints.append(("upperarm_twist_l", "upperarm_l", (1.5, 0, 0)))
            joints.append((n, "upperarm_twist_l", (1.5, 0, 0)))
        elif n == "hand_l":
            joints.append(("lowerarm_roll_l", "lowerarm_l", (1.5, 0, 0)))
            joints.append((n, "lowerarm_roll_l", (1.5, 0, 0)))
        else:
            joints.append((n, p, o))
    m = map_joints(_bvh_file(tmp_path, joints), list(HUMAN), HUMAN)
    assert m.joints == BODY_FOR_CHAR1


@pytest.mark.parametrize("mirror", [1, -1], ids=["facing+z", "facing-z"])
def test_names_that_say_nothing_by_topology(tmp_path, mirror):
    """Bones b00..b20: sides from the rest pose (up: towards the head; forward: towards the toes; left = up x
    forward), parts from the chains. Facing -z (x and z mirrored) the left limbs are the -x ones."""
    anon = {n: f"b{i:02d}" for i, (n, _, _) in enumerate(BODY)}
    joints = [(anon[n], anon.get(p), (mirror * o[0], o[1], mirror * o[2])) for n, p, o in BODY]
    m = map_joints(_bvh_file(tmp_path, joints), list(HUMAN), HUMAN)
    assert m.joints == {c: anon[b] for c, b in BODY_FOR_CHAR1.items()}
    assert all(m.reasons[c] == "topology" for c in HUMAN)


def test_names_win_over_the_rest_pose(tmp_path):
    """Limbs named Left on the -x side of a +z-facing body: the names are believed."""
    swapped = [(n.replace("_l", "_x").replace("_r", "_l").replace("_x", "_r")
                .replace("l_", "x_").replace(".R", ".L").replace("x_", "r_"), p, o) for n, p, o in BODY]
    rename = {a[0]: b[0] for a, b in zip(BODY, swapped)}
    joints = [(rename[n], rename.get(p), o) for n, p, o in BODY]
    m = map_joints(_bvh_file(tmp_path, joints), list(HUMAN), HUMAN)
    assert m.joints["left_shoulder"] == "upperarm_l" and m.joints["right_hip"] == "r_hip"
    assert m.joints["left_hip"] == "thigh.L"


def test_character_names_that_say_nothing(tmp_path):
    """A drawn character with its own names: parts from its chains, sides from the drawing (the character
    faces the viewer, its right on the picture's left)."""
    parents = {"base": None, "pelvis": "base", "chest": "pelvis", "noggin": "chest",
               "a1": "chest", "a2": "a1", "a3": "a2", "b1": "chest", "b2": "b1",
               "c1": "base", "c2": "c1", "d1": "base", "d2": "d1", "d3": "d2"}
    pos = {"base": (50, 100), "pelvis": (50, 100), "chest": (50, 60), "noggin": (52, 20),
           "a1": (30, 60), "a2": (15, 70), "a3": (5, 80), "b1": (70, 60), "b2": (85, 70),
           "c1": (40, 105), "c2": (38, 140), "d1": (60, 105), "d2": (62, 140), "d3": (64, 170)}
    m = map_joints(_bvh_file(tmp_path, BODY), list(parents), parents, char_positions=pos)
    assert m.joints == {"base": "pelvis", "pelvis": "pelvis", "chest": "spine_02", "noggin": "head",
                        "a1": "upperarm_r", "a2": "lowerarm_r", "a3": "hand_r", "b1": "upperarm_l", "b2": "lowerarm_l",
                        "c1": "thigh.R", "c2": "shin.R", "d1": "l_hip", "d2": "l_knee", "d3": "l_ankle"}
    assert m.reasons["a2"] == "topology" and m.reasons["chest"] == "synonym"
    # Without the drawing the sides of a1.. are unknown: those joints stay unmapped and say so.
    m = map_joints(_bvh_file(tmp_path, BODY), list(parents), parents)
    assert m.joints["a1"] is None and m.reasons["a1"] == "unmapped" and m.joints["noggin"] is None


def test_body_axes(tmp_path):
    up, forward, left = body_axes(_bvh_file(tmp_path, BODY))
    np.testing.assert_allclose(np.stack([up, forward, left]), np.eye(3)[[1, 2, 0]], atol=1e-12)
    with pytest.raises(InputError, match="cannot tell up and forward"):
        body_axes(_bvh_file(tmp_path, BODY[:5], name="spine_only.bvh"))


@pytest.mark.parametrize("clip, want", [("ad-fair1-dab.bvh", [[0, 0, 1], [0, -1, 0], [1, 0, 0]]),
                                        ("cmu-131_01.bvh", [[0, 1, 0], [0, 0, 1], [1, 0, 0]])])
def test_body_axes_of_the_shared_clips(clip, want):
    """fair1 is z-up facing -y, CMU y-up facing +z; both have the body's left on +x."""
    bvh = _clip(clip)
    axes = np.stack(body_axes(bvh))
    np.testing.assert_allclose(axes, want, atol=0.05)
    np.testing.assert_allclose(axes @ axes.T, np.eye(3), atol=1e-12)
    # In a frame: the thighs' line. In the rest pose it gives the rest axes back (the hips are level).
    rest_bvh = dataclasses.replace(bvh, motion=np.zeros_like(bvh.motion[:1]))
    np.testing.assert_allclose(np.stack(body_axes(rest_bvh, 0)), axes, atol=0.05)
    np.testing.assert_allclose(np.linalg.det(np.stack(body_axes(bvh, 0))), 1.0, atol=1e-12)


def test_body_axes_in_a_frame_follow_the_root():
    """fair1's dab starts with the root turned 158.9 degrees about z (up): the actor faces about +y."""
    bvh = _clip("ad-fair1-dab.bvh")
    assert bvh.channels[0][5] == "Zrotation" and bvh.motion[0, 5] == pytest.approx(158.9, abs=0.1)
    _, rest_forward, _ = body_axes(bvh)
    _, forward, _ = body_axes(bvh, 0)
    assert forward @ rest_forward < -0.9
    turn = np.deg2rad(bvh.motion[0, 5])  # the rest forward (-y) turned about z by the root's angle
    np.testing.assert_allclose(forward[:2], [np.sin(turn), -np.cos(turn)], atol=0.1)


# -- the shared clips onto the shared characters ---------------------------------------------------

def _is_ancestor(bvh, a, b):
    """BVH joint ``a`` is ``b`` or above it."""
    i, j = bvh.names.index(a), bvh.names.index(b)
    while j >= 0 and j != i:
        j = bvh.parents[j]
    return j == i


def test_char1_fair1_table():
    names, parents, pos = _character("char1")
    m = map_joints(_clip("ad-fair1-dab.bvh"), names, parents, char_positions=pos)
    assert {j: (m.joints[j], m.reasons[j]) for j in names} == CHAR1_FAIR1


@pytest.mark.parametrize("clip", ["cmu-131_01.bvh", "ad-cmu1-jumping_jacks.bvh"])
def test_char1_cmu_table(clip):
    names, parents, pos = _character("char1")
    m = map_joints(_clip(clip), names, parents, char_positions=pos)
    assert m.joints == CHAR1_CMU
    assert m.reasons["right_shoulder"] == "name" and m.reasons["right_hand"] == "synonym"


@pytest.mark.parametrize("char", ["char1", "char2", "char3", "char4", "char5", "char6"])
@pytest.mark.parametrize("clip", CLIPS)
def test_every_clip_onto_every_character(clip, char):
    bvh = _clip(clip)
    names, parents, pos = _character(char)
    m = map_joints(bvh, names, parents, char_positions=pos)
    assert set(m.joints) == set(names) and set(m.reasons) == set(names)
    assert set(m.reasons.values()) <= {"name", "synonym", "topology", "unmapped"}
    rest = bvh.rest_positions()
    quadruped = char == "char6"
    for j in names:
        b = m.joints[j]
        if b is None:
            assert quadruped and j in ("torso", "neck"), (j, m.describe())
            continue
        assert not bvh.is_end_site[bvh.names.index(b)]
        side = parse_joint_name(j).side
        if side is not None:  # a limb joint lands on a limb of the same side (a quadruped's front legs: the other)
            want = ({"L": "R", "R": "L"}[side] if quadruped and j.endswith("_f") else side)
            assert parse_joint_name(b).side == want, (j, b)
        p = parents[j]
        if p is not None and m.joints[p] is not None:  # bones follow BVH segments down the tree
            assert _is_ancestor(bvh, m.joints[p], b), (p, j, m.joints[p], b)
            if parse_joint_name(j).part in ("elbow", "wrist", "knee", "ankle"):  # limb bones have a length
                seg = rest[bvh.names.index(b)] - rest[bvh.names.index(m.joints[p])]
                assert np.linalg.norm(seg) > 1e-6
    if char in ("char1", "char2", "char3", "char4"):
        assert all(v is not None for v in m.joints.values()) and not m.notes
        assert m.joints["neck"] == "Head" and m.joints["root"] == m.joints["hip"] == bvh.names[0]


@pytest.mark.parametrize("clip", ["ad-fair1-dab.bvh", "cmu-131_01.bvh"])
def test_six_arms(clip):
    """char5: the three arms of a side all take that side's BVH arm; the note says so."""
    names, parents, pos = _character("char5")
    m = map_joints(_clip(clip), names, parents, char_positions=pos)
    for side in ("right", "left"):
        for part in ("shoulder", "elbow", "hand"):
            targets = {m.joints[f"{side}_{part}{k}"] for k in (1, 2, 3)}
            assert len(targets) == 1 and None not in targets
    human = map_joints(_clip(clip), list(HUMAN), HUMAN)
    assert m.joints["right_elbow2"] == human.joints["right_elbow"]
    assert any("3 arms a side" in n for n in m.notes) and "note: 3 arms a side" in m.describe()


def test_four_legs():
    """char6: hind legs take the legs of their side, front legs the other side's (a trot); the trunk follows the root."""
    names, parents, pos = _character("char6")
    m = map_joints(_clip("ad-fair1-zombie.bvh"), names, parents, char_positions=pos)
    assert m.joints["right_hip_b"] == "RightUpLeg" and m.joints["left_foot_b"] == "LeftFoot"
    assert m.joints["right_hip_f"] == "LeftUpLeg" and m.joints["left_knee_f"] == "RightLeg"
    assert m.reasons["right_hip_f"] == "topology"
    assert m.joints["torso"] is None and m.joints["neck"] is None and m.reasons["torso"] == "unmapped"
    assert any("four legs" in n for n in m.notes)
    # With _b/_f read as nothing, the drawing still tells the front (nearer the neck) from the back.
    rename = {n: re.sub(r"_f$", "_1", re.sub(r"_b$", "_2", n)) for n in names}
    m2 = map_joints(_clip("ad-fair1-zombie.bvh"), [rename[n] for n in names],
                    {rename[n]: (rename[p] if p else None) for n, p in parents.items()},
                    char_positions={rename[n]: v for n, v in pos.items()})
    assert {rename[n]: b for n, b in m.joints.items()} == m2.joints


def test_segments_and_describe():
    names, parents, pos = _character("char1")
    m = map_joints(_clip("ad-fair1-dab.bvh"), names, parents, char_positions=pos)
    segs = m.segments()
    assert segs["right_elbow"] == ("RightArm", "RightForeArm") and segs["torso"] == ("Hips", "Spine3")
    assert segs["root"] is None and segs["hip"] is None   # the root, and root -> hip (both Hips: no length)
    text = m.describe()
    lines = text.splitlines()
    assert lines[0].split() == ["character", "joint", "BVH", "joint", "how", "bone", "follows"]
    assert len(lines) == 2 + len(names)
    assert any(line.split()[:3] == ["right_shoulder", "RightArm", "synonym"] for line in lines)


# -- overrides -------------------------------------------------------------------------------------

def test_overrides_replace_any_entry(tmp_path):
    bvh = _bvh_file(tmp_path, BODY)
    m = map_joints(bvh, list(HUMAN), HUMAN, overrides={"neck": "neck_01", "right_hand": None})
    assert m.joints["neck"] == "neck_01" and m.reasons["neck"] == "override"
    assert m.joints["right_hand"] is None and m.reasons["right_hand"] == "override"
    assert m.joints["left_hand"] == "hand_l"
    with pytest.raises(InputError, match="overrides: character joint 'tail' does not exist"):
        map_joints(bvh, list(HUMAN), HUMAN, overrides={"tail": "head"})
    with pytest.raises(InputError, match="overrides: neck: BVH joint 'Neck' does not exist"):
        map_joints(bvh, list(HUMAN), HUMAN, overrides={"neck": "Neck"})


def test_override_file(tmp_path):
    bvh = _bvh_file(tmp_path, BODY)
    path = tmp_path / "mapping.yaml"
    path.write_text("neck: neck_01   # the drawing's neck point is low\nright_hand: null\n")
    assert load_joint_overrides(path, bvh.names, HUMAN) == {"neck": "neck_01", "right_hand": None}
    path.write_text("")
    assert load_joint_overrides(path, bvh.names, HUMAN) == {}
    for text, message in [("tail: head\n", "character joint 'tail' does not exist"),
                          ("neck: Nek\n", "neck: BVH joint 'Nek' does not exist"),
                          ("- neck\n", "expected a mapping"),
                          ("neck: [head\n", "invalid YAML")]:
        path.write_text(text)
        with pytest.raises(InputError) as err:
            load_joint_overrides(path, bvh.names, HUMAN)
        assert str(path) in str(err.value) and message in str(err.value), str(err.value)
    with pytest.raises(InputError, match="no such joint-mapping file"):
        load_joint_overrides(tmp_path / "absent.yaml", bvh.names, HUMAN)


def test_bad_character_input(tmp_path):
    bvh = _bvh_file(tmp_path, BODY)
    with pytest.raises(InputError, match="char_names: expected unique"):
        map_joints(bvh, ["root", "root"], [None, 0])
    with pytest.raises(InputError, match="char_parents: joint 'hip': parent 'ghost'"):
        map_joints(bvh, ["root", "hip"], {"root": None, "hip": "ghost"})
    with pytest.raises(InputError, match="char_parents: expected 2 parents"):
        map_joints(bvh, ["root", "hip"], [None])
    with pytest.raises(InputError, match="char_parents: expected a root"):
        map_joints(bvh, ["a", "b"], {"a": "b", "b": "a"})
    with pytest.raises(InputError, match="char_parents: expected a tree of parents, got a cycle among joints b, c"):
        map_joints(bvh, ["a", "b", "c"], {"a": None, "b": "c", "c": "b"})
    with pytest.raises(InputError, match=r"char_positions: expected shape \(2, 2\)"):
        map_joints(bvh, ["root", "hip"], [-1, 0], char_positions=[[0, 0]])
    with pytest.raises(InputError, match=r"char_positions: expected \(x, y\) pixels"):
        map_joints(bvh, ["root", "hip"], [-1, 0], char_positions={"root": "here", "hip": (0, 1)})
    m = map_joints(bvh, ["root", "hip"], [-1, 0], char_positions=[[0, 0], [0, 1]])  # indices work too
    assert isinstance(m, JointMapping) and m.joints == {"root": "pelvis", "hip": "pelvis"}
