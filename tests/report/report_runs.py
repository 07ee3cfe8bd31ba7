"""Run folders for the report tests (module fixtures: a second conftest.py would shadow tests/conftest.py's
``from conftest import ...``): a small cartoon demo and a synthetic rig recovery, made once per module."""
from __future__ import annotations

import pathlib

import pytest

from torchretarget.cli import main

CONFIGS = pathlib.Path(__file__).resolve().parents[2] / "configs"
HOSTILE_NAME = "<script>window.__pwned=1</script>"  # a user's value: must show as text, never run


@pytest.fixture(scope="module")
def cartoon_run(tmp_path_factory) -> pathlib.Path:
    out = tmp_path_factory.mktemp("report") / "cartoon"
    assert main(["demo", "--out", str(out), "--no-progress", "--set", "source.synthetic.n_frames=8",
                 "--set", "source.synthetic.width=128", "--set", "source.synthetic.height=128",
                 "--set", "target.render.mp4=false", "--set", "target.render.supersample=1"]) == 0
    return out


@pytest.fixture(scope="module")
def rig_run(tmp_path_factory) -> pathlib.Path:
    out = tmp_path_factory.mktemp("report") / "rig"
    assert main(["run", str(CONFIGS / "rig_recovery_synthetic.yaml"), "--out", str(out), "--no-progress",
                 "--set", "desired.step=4", "--set", f"name={HOSTILE_NAME}"]) == 0
    return out
