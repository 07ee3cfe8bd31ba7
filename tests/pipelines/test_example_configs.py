"""Every example config in configs/ runs, in a small mode (few frames, cheap outputs).

Configs on ../shared/data skip when it is absent; the built-in ones always run. Configs that other
tests already run in full (Kenney and Muybridge capture, cat->lion, CesiumMan recovery, robot->female)
are run here too, in their small mode, so that no example can rot unnoticed.
"""
import json
import pathlib

import pytest

from torchretarget.cli import main
from torchretarget.config import load_config

CONFIGS = pathlib.Path(__file__).resolve().parents[2] / "configs"
SHARED = CONFIGS.parent.parent / "shared" / "data"

# task -> overrides that keep a run small
SMALL = {
    "cartoon": ["source.stop=4", "source.synthetic.n_frames=6", "output.overlay=false",
                "target.render.mp4=false", "target.render.png_frames=false", "target.render.debug_overlay=false",
                "target.baseline=false"],
    "deformation_transfer": ["source.stop=2"],
    "rig_recovery": ["desired.stop=3"],
    "rig_retarget": ["source.stop=3"],
    "motion_to_drawing": ["motion.stop=9", "motion.fps=10", "character.mesh.max_edge=30", "character.render.mp4=false",
                          "character.render.png_frames=false", "character.render.debug_overlay=false",
                          "character.render.spritesheet=false"],
}


def _uses_shared_data(path: pathlib.Path) -> bool:
    return "shared/data" in path.read_text()


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*.yaml")), ids=lambda p: p.stem)
def test_example_config_runs_small(path, tmp_path):
    if _uses_shared_data(path) and not SHARED.is_dir():
        pytest.skip(f"{path.name} uses {SHARED}, which is absent")
    task = load_config(path).task
    overrides = [o for o in SMALL[task] if _applies(path, o)] + ["run.progress=false"]
    args = ["run", str(path), "--out", str(tmp_path / "run")]
    for o in overrides:
        args += ["--set", o]
    assert main(args) == 0
    info = json.loads((tmp_path / "run" / "run.json").read_text())
    assert info["task"] == task
    assert (tmp_path / "run" / "metrics.json").is_file()


def _applies(path, override):
    """Drop overrides of sections the config does not have (e.g. target.* on a capture-only config)."""
    key = override.split("=", 1)[0]
    cfg = load_config(path)
    node = cfg
    for part in key.split(".")[:-1]:
        node = getattr(node, part, None)
        if node is None:
            return False
    return hasattr(node, key.split(".")[-1])
