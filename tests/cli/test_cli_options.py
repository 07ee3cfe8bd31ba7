"""CLI options: --set needs KEY=VALUE in one argument, --no-progress reaches the resolved config."""
import pathlib

import pytest
import yaml

from torchretarget.cli import main


def _config(tmp_path) -> pathlib.Path:
    path = tmp_path / "c.yaml"
    path.write_text("task: cartoon\nsource:\n  synthetic: {n_frames: 4, width: 64, height: 64}\n")
    return path


@pytest.mark.parametrize("command", ["run", "validate"])
def test_set_without_equals_is_a_clear_error(tmp_path, capsys, command):
    with pytest.raises(SystemExit) as exc:
        main([command, str(_config(tmp_path)), "--set", "run.seed", "3"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "KEY=VALUE" in err and "'run.seed'" in err and f"torchretarget {command}" in err


def test_validate_resolves_set_and_prints_it(tmp_path, capsys):
    assert main(["validate", str(_config(tmp_path)), "--set", "run.seed=7"]) == 0
    assert yaml.safe_load(capsys.readouterr().out)["run"]["seed"] == 7


def test_no_progress_reaches_the_run_config(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", str(_config(tmp_path)), "--out", str(out), "--no-progress"]) == 0
    resolved = yaml.safe_load((out / "config.yaml").read_text())
    assert resolved["run"]["progress"] is False
    assert "tracking:" not in capsys.readouterr().err  # no tqdm bar was drawn
