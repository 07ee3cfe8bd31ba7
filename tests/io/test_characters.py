"""The AnimatedDrawings reader keeps the skeleton's bones (parents) and refuses unknown parents."""
import pathlib

import pytest

from torchretarget.core.errors import InputError
from torchretarget.io.characters import read_animated_drawing

DATA = pathlib.Path(__file__).resolve().parents[3] / "shared" / "data" / "characters" / "animated-drawings"


def _folder(tmp_path, skeleton_yaml):
    folder = tmp_path / "char"
    folder.mkdir()
    (folder / "texture.png").write_bytes(b"")
    (folder / "mask.png").write_bytes(b"")
    (folder / "char_cfg.yaml").write_text(skeleton_yaml)
    return folder


def test_parents_read(tmp_path):
    ch = read_animated_drawing(_folder(tmp_path, "skeleton:\n- {name: root, loc: [1, 2], parent: null}\n"
                                                 "- {name: hip, loc: [1, 2], parent: root}\n"
                                                 "- {name: knee, loc: [1, 9], parent: hip}\n"))
    assert ch.parents == {"root": None, "hip": "root", "knee": "hip"}


def test_unknown_parent_named(tmp_path):
    with pytest.raises(InputError, match="'ghost'"):
        read_animated_drawing(_folder(tmp_path, "skeleton:\n- {name: root, loc: [1, 2], parent: null}\n"
                                                "- {name: hip, loc: [1, 2], parent: ghost}\n"))


@pytest.mark.skipif(not (DATA / "char5").is_dir(), reason="../shared/data/characters/animated-drawings absent")
def test_six_arms_parents():
    ch = read_animated_drawing(DATA / "char5")
    assert len(ch.parents) == 28 and ch.parents["left_hand3"] == "left_elbow3" and ch.parents["root"] is None


def test_cycle_refused_naming_the_file(tmp_path):
    folder = _folder(tmp_path, "skeleton:\n- {name: root, loc: [1, 2], parent: null}\n"
                               "- {name: hip, loc: [1, 2], parent: knee}\n"
                               "- {name: knee, loc: [1, 9], parent: hip}\n")
    with pytest.raises(InputError, match="cycle") as err:
        read_animated_drawing(folder)
    assert "char_cfg.yaml" in str(err.value)
