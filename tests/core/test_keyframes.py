"""The one keyframe parser: the same rules and errors for rig edits and cartoon key-point corrections."""
import pytest

from torchretarget.core.errors import InputError
from torchretarget.core.keyframes import (KeyEdit, as_mapping, check_edits, frame_index, key_texts, keys_from_file,
                                          parse_keys)


def test_frame_index_accepts_integers_only():
    assert frame_index(6, "k") == 6 and frame_index("12", "k") == 12 and frame_index(3.0, "k") == 3
    import numpy as np
    assert frame_index(np.int64(4), "k") == 4
    for bad in (2.5, "2.5", "six", True, None, [1]):
        with pytest.raises(InputError, match="is not an integer frame index"):
            frame_index(bad, "k")
    with pytest.raises(InputError, match="k: frame 9 is out of range: the clip has 5 frames"):
        frame_index(9, "k", 5)


@pytest.mark.parametrize("kind, text", [("param", "2.5:Middle.rz=0.1"), ("point", "2.5:l_hand=1,2")])
def test_fractional_frame_refused_for_both_kinds(kind, text):
    with pytest.raises(InputError, match=r"--key '2\.5:.*': frame '2\.5' is not an integer frame index"):
        parse_keys([text], kind)
    with pytest.raises(InputError, match="frame 2.5 is not an integer frame index"):
        parse_keys({2.5: {"x": 0.1 if kind == "param" else [1, 2]}}, kind)


def test_param_and_point_values():
    edits = parse_keys(["6:Middle.rz=0.4", "6:Tip.rx=-1e-1", "2: Base.tx = 3"], "param")
    assert as_mapping(edits) == {6: {"Middle.rz": 0.4, "Tip.rx": -0.1}, 2: {"Base.tx": 3.0}}
    assert edits[0] == KeyEdit(6, "Middle.rz", 0.4, "--key '6:Middle.rz=0.4'")
    assert as_mapping(parse_keys("4:l_hand=140.5, 90", "point")) == {4: {"l_hand": (140.5, 90.0)}}
    assert as_mapping(parse_keys({"4": {"l_hand": [1, 2]}}, "point")) == {4: {"l_hand": (1.0, 2.0)}}
    with pytest.raises(InputError, match="expected FRAME:PARAM=VALUE, e.g. 6:LowerLeg.L.rx=0.4"):
        parse_keys(["6-Middle.rz=0.4"], "param")
    with pytest.raises(InputError, match="value 'abc' is not a number"):
        parse_keys(["6:Middle.rz=abc"], "param")
    with pytest.raises(InputError, match="expected a number"):
        parse_keys(["6:Middle.rz=1,2"], "param")  # a position where a number is expected
    with pytest.raises(InputError, match=r"FRAME:KEYPOINT=X,Y for a cartoon run, e\.g\. 6:l_hand=140,120"):
        parse_keys(["6:l_hand=abc"], "point")
    with pytest.raises(InputError, match="expected a position X,Y"):
        parse_keys(["6:l_hand=3"], "point")
    with pytest.raises(InputError, match="got none"):
        parse_keys([], "param")
    assert key_texts({6: {"a": 0.5}, 2: {"l_hand": (1.0, 2.5)}}) == ["2:l_hand=1,2.5", "6:a=0.5"]


def test_keys_file_labels_each_edit_with_its_line(tmp_path):
    path = tmp_path / "edits.yaml"
    path.write_text("# frame: {name: value}\n6: {Middle.rz: 0.4}\n12:\n  l_hand: [140, 120]\n  Tip.rx: -0.1\n")
    edits = keys_from_file(path)
    assert [(e.frame, e.name, e.value, e.where) for e in edits] == [
        (6, "Middle.rz", 0.4, f"{path}:2"), (12, "l_hand", (140.0, 120.0), f"{path}:4"),
        (12, "Tip.rx", -0.1, f"{path}:5")]
    path.write_text("6: {a: 1}\n2.5: {a: 1}\n")
    with pytest.raises(InputError, match=rf"{path}:2: frame 2.5 is not an integer frame index"):
        keys_from_file(path)
    path.write_text("6: {a: 1}\n7: {b: fast}\n")
    with pytest.raises(InputError, match=rf"{path}:2: frame 7, b: expected a number \(rig parameter\) or \[x, y\]"):
        keys_from_file(path)
    # a later check (a name the rig lacks) names the file and line, a --key flag as before
    path.write_text("6: {a: 1}\n7: {b: 2}\n")
    edits = keys_from_file(path) + parse_keys(["8:c=1"], "param")

    def refuse(names):
        def check(e, where):
            if e.name in names:
                raise InputError(f"{where}[{e.frame}]: no parameter named {e.name!r}")
        return check

    with pytest.raises(InputError, match=rf"^{path}:2: key\[7\]: no parameter named 'b'$"):
        check_edits(edits, refuse({"b"}))
    with pytest.raises(InputError, match=r"^--key\[8\]: no parameter named 'c'$"):
        check_edits(edits, refuse({"c"}))
