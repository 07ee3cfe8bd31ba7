"""One run context for execute() and both refiners: the folder, the log, threads, warnings, run.json."""
import json
import warnings

import pytest
import torch

from torchretarget.core.errors import InputError, RetargetWarning
from torchretarget.pipelines import run_context


def test_warnings_are_recorded_and_threads_restored(tmp_path):
    before = torch.get_num_threads()
    want = 1 if before > 1 else 2
    with pytest.warns(RetargetWarning, match="careful"):
        with run_context(tmp_path / "r", threads=want) as ctx:
            assert torch.get_num_threads() == want
            warnings.warn("careful: something", RetargetWarning)
            (ctx.path / "x.txt").write_text("x")
            # what every run writes before it finishes (the report, written with run.json, reads them)
            (ctx.path / "config.yaml").write_text("task: t\n")
            (ctx.path / "metrics.json").write_text('{"a": 1}')
            ctx.finish(task="t", name="n", summary={"a": 1})
    assert torch.get_num_threads() == before
    record = json.loads((tmp_path / "r" / "run.json").read_text())
    assert record["warnings"] == ["careful: something"] and record["task"] == "t" and record["seconds"] >= 0
    assert "careful: something" in (tmp_path / "r" / "run.log").read_text()


def test_a_failure_leaves_no_folder_and_restores_threads(tmp_path):
    before = torch.get_num_threads()
    with pytest.raises(InputError):
        with run_context(tmp_path / "r", threads=1 if before > 1 else 2):
            raise InputError("bad")
    assert torch.get_num_threads() == before
    assert list(tmp_path.iterdir()) == []
