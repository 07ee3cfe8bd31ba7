"""``run.device``: checked against the machine (status 2 naming the key), and a run on another device
records which stages stay on the CPU and why (issue 14 item 5)."""
from __future__ import annotations

import json
import types

import pytest
import torch
import yaml

import torchretarget.pipelines as pipelines
from torchretarget.cli import main
from torchretarget.config import TASKS, config_from_data
from torchretarget.config.common import check_device
from torchretarget.core.errors import ConfigError

HAS_CUDA = torch.cuda.is_available()


def _config(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump({"task": "cartoon", "source": {"synthetic": {"n_frames": 2}}}))
    return path


@pytest.mark.skipif(HAS_CUDA, reason="this machine has CUDA: run.device=cuda is valid here")
@pytest.mark.parametrize("command", ["validate", "run"])
def test_cuda_without_cuda_exits_2_naming_the_key(tmp_path, capsys, command):
    out = tmp_path / "out"
    extra = ["--out", str(out)] if command == "run" else []
    assert main([command, str(_config(tmp_path)), "--set", "run.device=cuda", *extra]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: run.device: expected a device this machine has, "
                                                   "got 'cuda': torch sees no CUDA device")
    assert not out.exists()


def test_bad_device_names_are_config_errors():
    check_device("cpu")
    with pytest.raises(ConfigError, match=r"run.device: expected a torch device .* got 'gpu'"):
        check_device("gpu")
    with pytest.raises(ConfigError, match=r"run.device: expected 'cpu', 'cuda', 'cuda:N' or 'mps', got 'meta'"):
        check_device("meta")
    if HAS_CUDA:
        check_device("cuda")
        n = torch.cuda.device_count()
        with pytest.raises(ConfigError, match=f"expected cuda:0..cuda:{n - 1}"):
            check_device(f"cuda:{n}")


def test_a_run_on_another_device_records_which_stages_stay_on_the_cpu(tmp_path, monkeypatch):
    # as on a CUDA machine: the device check passes, the task's body is a stub (the warning is execute's)
    cfg = config_from_data({"task": "rig_retarget", "source": {"path": "a.glb"}, "target": {"path": "b.glb"},
                            "run": {"device": "cuda:0"}})
    monkeypatch.setattr(pipelines, "check_device", lambda device: None)
    monkeypatch.setattr(pipelines, "pipeline_module", lambda task: types.SimpleNamespace(run=lambda *a: {}))
    with pytest.warns(Warning, match="run.device='cuda:0': task rig_retarget runs on the CPU"):
        out, _ = pipelines.execute(cfg, tmp_path / "run")
    warnings = json.loads((out / "run.json").read_text())["warnings"]
    assert len(warnings) == 1 and "deformation transfer (scipy sparse" in warnings[0]
    assert "rig recovery" in warnings[0]
    # every task says where its stages run
    assert set(pipelines.CPU_STAGES) == set(TASKS)


def test_cpu_runs_record_no_device_warning(tmp_path, monkeypatch):
    cfg = config_from_data({"task": "rig_retarget", "source": {"path": "a.glb"}, "target": {"path": "b.glb"}})
    monkeypatch.setattr(pipelines, "pipeline_module", lambda task: types.SimpleNamespace(run=lambda *a: {}))
    out, _ = pipelines.execute(cfg, tmp_path / "run")
    assert json.loads((out / "run.json").read_text())["warnings"] == []
