"""Run folders are written whole or not at all and never overwrite a previous run."""
import pytest

from torchretarget.core.errors import OutputError
from torchretarget.io.files import atomic_path, write_json
from torchretarget.io.run_folder import RunFolder


def test_complete_run_is_renamed_into_place(tmp_path):
    out = tmp_path / "run"
    with RunFolder(out) as run:
        assert not out.exists()
        write_json(run.path / "a.json", {"x": 1})
    assert (out / "a.json").is_file()
    assert [p.name for p in tmp_path.iterdir()] == ["run"]


def test_failed_run_leaves_nothing(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(RuntimeError):
        with RunFolder(out) as run:
            write_json(run.path / "a.json", {"x": 1})
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_interrupted_run_leaves_nothing(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        with RunFolder(out) as run:
            (run.path / "partial.bin").write_bytes(b"123")
            raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


def test_existing_results_are_never_overwritten(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "old.json").write_text("{}")
    with pytest.raises(OutputError, match="already exists"):
        RunFolder(out)
    assert (out / "old.json").read_text() == "{}"


def test_atomic_path_keeps_old_file_on_failure(tmp_path):
    target = tmp_path / "f.txt"
    target.write_text("old")
    with pytest.raises(ValueError):
        with atomic_path(target) as tmp:
            tmp.write_text("new, half written")
            raise ValueError
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["f.txt"]
