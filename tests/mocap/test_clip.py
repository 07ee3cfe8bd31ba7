"""Heading pairs: the character's left/right joints paired by the package's one joint-name rule, in
every naming convention the BVH files and rigs use."""
import pathlib
import re

import pytest

from torchretarget.mocap.clip import heading_pairs

DATA = pathlib.Path(__file__).resolve().parents[3] / "shared" / "data" / "motion" / "bvh"
BVH = ["Hips", "LeftUpLeg", "RightUpLeg", "LeftArm", "RightArm"]


@pytest.mark.parametrize("left, right", [
    ("left_hip", "right_hip"),      # AnimatedDrawings
    ("l_hip", "r_hip"),             # snake case, one letter
    ("hip.L", "hip.R"),             # Blender
    ("LeftUpLeg", "RightUpLeg"),    # the AnimatedDrawings / Mixamo BVHs
    ("mixamorig:LeftUpLeg", "mixamorig:RightUpLeg"),
    ("LHipJoint", "RHipJoint"),     # CMU
    ("lhand", "rhand"),             # CMU, glued
    ("left_hand3", "right_hand3"),  # a numbered limb (six-armed char5)
])
def test_pairs_in_every_convention(left, right):
    # the pair is found whichever order the joints come in, and ordered by the BVH sides
    assert heading_pairs(["root", left, right], [0, 1, 2], BVH) == ([1], [2])
    assert heading_pairs(["root", right, left], [0, 2, 1], BVH) == ([1], [2])


def test_only_the_same_name_on_the_other_side_pairs():
    # different words, numbers or variants do not pair; a side-less name never does
    names = ["root", "left_hip", "right_knee", "left_hand1", "right_hand2", "hip_b_l", "hip_f_r", "hip"]
    assert heading_pairs(names, [0, 1, 2, 3, 4, 1, 2, 0], BVH) == ([], [])
    # a quadruped's variants pair within themselves; a pair mapped the BVH's other way round is swapped
    names = ["root", "left_hip_b", "right_hip_b", "left_hip_f", "right_hip_f"]
    assert heading_pairs(names, [0, 1, 2, 2, 1], BVH) == ([1], [2])


@pytest.mark.skipif(not DATA.is_dir(), reason="../shared/data/motion/bvh absent")
def test_the_shared_bvhs_own_names_pair_by_side():
    # each shared BVH's joints as a character's: every Left*/L*/l* joint pairs with its Right*/R*/r* twin
    from torchretarget.io.bvh import load_bvh

    for path in sorted(DATA.glob("*.bvh")):
        names = list(load_bvh(path).names)
        left, right = heading_pairs(names, list(range(len(names))), names)
        # naive reference: a leading Left/L/l swapped for Right/R/r names the twin
        twins = {}
        for k, n in enumerate(names):
            m = re.match(r"(Left|L(?=[A-Z])|l(?=[a-z]))(.*)", n)
            o = {"Left": "Right", "L": "R", "l": "r"}[m.group(1)] + m.group(2) if m else None
            if o in names:
                twins[k] = names.index(o)
        assert sorted(zip(left, right)) == sorted(twins.items()), path.name
        assert {"LeftHip", "LHipJoint", "lhand"} <= {names[a] for a in left} or "LeftUpLeg" in names, path.name
