"""Config loading: defaults, unknown keys, types, ranges, paths, overrides."""
import pathlib

import pytest
import yaml

from torchretarget.config import config_from_data, dump_config, load_config
from torchretarget.config.schema import describe
from torchretarget.config.cartoon import CartoonConfig
from torchretarget.core.errors import ConfigError


def test_defaults_fill_everything_and_round_trip(tmp_path):
    cfg = config_from_data({"task": "cartoon"})
    assert cfg.capture.contour.n_points == 150
    assert cfg.capture.shape_context.n_radial >= 1
    text = dump_config(cfg)
    path = tmp_path / "c.yaml"
    path.write_text(text)
    again = load_config(path)
    assert dump_config(again) == text


@pytest.mark.parametrize("data, fragment", [
    ({"task": "cartoon", "capture": {"contor": {}}}, "capture.contor: unknown key"),
    ({"task": "cartoon", "capture": {"contour": {"n_points": "many"}}}, "capture.contour.n_points: expected an integer"),
    ({"task": "cartoon", "capture": {"contour": {"n_points": 3}}}, "capture.contour.n_points: expected a value >= 8"),
    ({"task": "cartoon", "capture": {"tracking": {"anchor": "last"}}}, "capture.tracking.anchor: expected one of"),
    ({"task": "cartoon", "capture": {"tracking": {"keep_inside": "yes"}}}, "expected true or false"),
    ({"task": "cartoon", "source": {"frames": "https://example.com/a.gif"}}, "expected a local path"),
    ({"task": "cartoon", "source": {"keypoints": {"hand": [1, 2, 3]}}}, "source.keypoints.hand"),
    ({"task": "cartoon", "capture": {"shape_context": {"r_inner": 2.0, "r_outer": 1.0}}}, "r_outer"),
    ({"task": "cartoonz"}, "task: expected one of"),
    ({"capture": {}}, "task: required key is missing"),
    ([1, 2], "expected a mapping"),
])
def test_bad_configs_name_the_key(data, fragment):
    with pytest.raises(ConfigError) as err:
        config_from_data(data)
    assert fragment in str(err.value)


def test_paths_resolve_relative_to_the_config_file(tmp_path):
    sub = tmp_path / "cfgs"
    sub.mkdir()
    (sub / "c.yaml").write_text(yaml.safe_dump({"task": "cartoon", "source": {"frames": "../clips/walk"}}))
    cfg = load_config(sub / "c.yaml")
    assert cfg.source.frames == sub / "../clips/walk"
    assert cfg.source.frames.is_absolute()


def test_overrides_are_typed_and_checked(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("task: cartoon\n")
    cfg = load_config(path, ["capture.contour.n_points=200", "capture.matching.method=sinkhorn",
                             "source.keypoints={a: [1, 2]}"])
    assert cfg.capture.contour.n_points == 200
    assert cfg.capture.matching.method == "sinkhorn"
    assert cfg.source.keypoints == {"a": (1.0, 2.0)}
    with pytest.raises(ConfigError, match="capture.contour.n_points"):
        load_config(path, ["capture.contour.n_points=abc"])
    with pytest.raises(ConfigError, match="expected KEY=VALUE"):
        load_config(path, ["capture.contour.n_points"])
    with pytest.raises(ConfigError, match="not a section"):
        load_config(path, ["task.x=1"])


def test_yaml_errors_name_file_and_line(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("task: cartoon\ncapture: [unclosed\n")
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert "broken.yaml" in str(err.value) and "line" in str(err.value)
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.yaml")


def test_yaml_is_loaded_safely(tmp_path):
    path = tmp_path / "evil.yaml"
    path.write_text("task: !!python/object/apply:os.system ['echo hi']\n")
    with pytest.raises(ConfigError, match="invalid YAML"):
        load_config(path)


def test_every_field_is_documented():
    rows = describe(CartoonConfig)
    assert len(rows) > 30
    undocumented = [key for key, _, _, doc in rows if not doc.strip()]
    assert undocumented == []


def test_example_configs_validate():
    root = pathlib.Path(__file__).resolve().parents[2] / "configs"
    paths = sorted(root.glob("*.yaml"))
    assert paths, "configs/ holds example configs"
    for p in paths:
        load_config(p)  # paths to missing data are fine here: only running needs the files
