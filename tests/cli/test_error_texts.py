"""Error texts a new user met (issue 14, item 8): each says what was expected, what came, and where."""
import pathlib

import pytest
import torch
import yaml

from torchretarget.cli import main
from torchretarget.core.errors import InputError


def _config(tmp_path: pathlib.Path, **extra) -> pathlib.Path:
    path = tmp_path / "cfg" / "c.yaml"
    path.parent.mkdir(exist_ok=True)
    path.write_text(yaml.safe_dump({"task": "deformation_transfer",
                                    "source": {"reference": "ref.obj", "poses": "poses/*.obj"},
                                    "target": {"reference": "ref.obj"}, "markers": {"pairs": [[0, 0]]}, **extra}))
    (path.parent / "ref.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (path.parent / "poses").mkdir(exist_ok=True)
    (path.parent / "poses" / "p1.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    return path


@pytest.mark.parametrize("command", ["validate", "run"])
def test_missing_input_paths_exit_2_naming_the_key_and_the_folder(tmp_path, capsys, command):
    cfg = _config(tmp_path)
    assert main(["validate", str(cfg)]) == 0
    capsys.readouterr()
    out = tmp_path / "out"
    extra = ["--out", str(out)] if command == "run" else []
    assert main([command, str(cfg), "--set", "source.poses=nope/*.obj", *extra]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: ")
    assert "source.poses: no file matches" in err and f"'nope/*.obj' relative to {cfg}'s folder" in err
    assert not out.exists()
    assert main([command, str(cfg), "--set", "target.reference=gone.obj", *extra]) == 2
    err = capsys.readouterr().err
    assert f"target.reference: {cfg.parent / 'gone.obj'} not found ('gone.obj' relative to {cfg}'s folder" in err


def test_arap_solve_reports_the_shape_it_was_given():
    import torchretarget as tr

    square = torch.tensor([[0.0, 0], [1, 0], [1, 1], [0, 1]])
    arap = tr.ARAPDeformer(square, torch.tensor([[0, 1, 2], [0, 2, 3]]), torch.arange(3))
    with pytest.raises(InputError, match=r"handle_positions: expected shape 3x2 or Bx3x2, got \(2, 2\)$"):
        arap.solve(square[:2])


def test_channels_last_frames_say_what_is_expected():
    import torchretarget as tr

    with pytest.raises(InputError, match=r"expected \(F, C, H, W\).*got shape \(2, 32, 32, 4\) \(channels last\?"):
        tr.track_keypoints(torch.rand(2, 32, 32, 4), [[3.0, 3.0]])


def test_cartoon_key_hint_uses_the_demos_names():
    from torchretarget.core.keyframes import parse_keys
    from torchretarget.synthetic.cartoon import synthetic_cartoon

    names = synthetic_cartoon(n_frames=2, width=64, height=64).joint_names
    with pytest.raises(InputError) as info:
        parse_keys(["6:hand"], "point")
    hint = str(info.value).split("e.g. ")[1]
    assert hint.split(":")[1].split("=")[0] in names  # l_hand, a name the demo's capture has
