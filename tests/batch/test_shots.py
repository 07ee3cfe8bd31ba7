"""Shots of a batch: configs (globs expanded by us) x every --grid combination, with stable folder names."""
import pathlib

import pytest

from torchretarget.batch import expand_shots, parse_grid
from torchretarget.core.errors import ConfigError


def _configs(tmp_path, *names):
    for name in names:
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("task: rig_recovery\n")
    return tmp_path


def test_parse_grid_splits_at_top_level_commas_only():
    assert parse_grid("recovery.wu=10,100") == ("recovery.wu", ["10", "100"])
    assert parse_grid("recovery.solve=[a,b], [c]") == ("recovery.solve", ["[a,b]", "[c]"])
    assert parse_grid("name='x,y',z") == ("name", ["'x,y'", "z"])
    assert parse_grid("run.seed=3") == ("run.seed", ["3"])


@pytest.mark.parametrize("text, message", [
    ("recovery.wu", "no values"), ("recovery.wu=", "no values"), ("=1,2", "no key"),
    ("recovery.wu=1,,2", "empty one"), ("recovery.wu=1,1", "distinct"), ("a..b=1", "dotted key"),
    ("a=[1,2", "not valid YAML"),
])
def test_parse_grid_refuses_bad_text(text, message):
    with pytest.raises(ConfigError, match=message):
        parse_grid(text)


def test_every_config_times_every_combination_last_grid_fastest(tmp_path):
    _configs(tmp_path, "b.yaml", "a.yaml")
    shots = expand_shots([str(tmp_path / "*.yaml")], ["run.seed=1"], ["recovery.wu=10,100", "desired.stop=2,3"])
    # 2 configs (sorted) x 2 x 2, the last grid varying fastest
    assert [s.name for s in shots] == [
        "a-recovery.wu=10-desired.stop=2", "a-recovery.wu=10-desired.stop=3",
        "a-recovery.wu=100-desired.stop=2", "a-recovery.wu=100-desired.stop=3",
        "b-recovery.wu=10-desired.stop=2", "b-recovery.wu=10-desired.stop=3",
        "b-recovery.wu=100-desired.stop=2", "b-recovery.wu=100-desired.stop=3"]
    assert shots[1].overrides == ("run.seed=1", "recovery.wu=10", "desired.stop=3")
    assert shots[1].grid == (("recovery.wu", "10"), ("desired.stop", "3"))
    assert shots[0].config.name == "a.yaml"


def test_no_grid_one_shot_per_config_named_by_stem_and_each_config_once(tmp_path):
    _configs(tmp_path, "walk.yaml")
    shots = expand_shots([str(tmp_path / "walk.yaml"), str(tmp_path / "*.yaml")])
    assert [(s.name, s.overrides) for s in shots] == [("walk", ())]


def test_names_keep_only_safe_characters(tmp_path):
    _configs(tmp_path, "my walk.yaml")
    shots = expand_shots([str(tmp_path / "*.yaml")], grids=["recovery.solve=[Hip*, Knee/L]"])
    assert shots[0].name == "my_walk-recovery.solve=_Hip___Knee_L_"  # "[", "*", ",", " ", "/", "]"


def test_recursive_glob_and_same_stem_twice_is_refused(tmp_path):
    _configs(tmp_path, "x/shot.yaml", "y/shot.yaml")
    with pytest.raises(ConfigError, match="both make the shot 'shot'"):
        expand_shots([str(tmp_path / "**" / "*.yaml")])


def test_glob_matching_nothing_is_an_error_but_a_missing_file_is_a_shot(tmp_path):
    with pytest.raises(ConfigError, match=r"no config file matches"):
        expand_shots([str(tmp_path / "*.yaml")])
    # a missing file is that shot's failure (it does not load), not the batch's
    assert [s.name for s in expand_shots([str(tmp_path / "gone.yaml")])] == ["gone"]
    assert expand_shots([str(tmp_path / "gone.yaml")])[0].config == pathlib.Path(tmp_path / "gone.yaml")


def test_a_key_gridded_twice_is_refused(tmp_path):
    _configs(tmp_path, "a.yaml")
    with pytest.raises(ConfigError, match="each key once"):
        expand_shots([str(tmp_path / "a.yaml")], grids=["run.seed=1,2", "run.seed=3"])


def test_memory_per_task_kind_has_a_default_for_kinds_added_later():
    from torchretarget.batch import TASK_MEMORY_MB, task_memory
    from torchretarget.batch.runner import DEFAULT_MEMORY_MB

    assert {"cartoon", "deformation_transfer", "rig_recovery", "rig_retarget"} <= set(TASK_MEMORY_MB)
    assert task_memory("rig_retarget") == TASK_MEMORY_MB["rig_retarget"] * 2 ** 20
    assert task_memory("motion_to_drawing") == DEFAULT_MEMORY_MB * 2 ** 20
