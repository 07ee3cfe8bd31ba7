"""Run folders: written under a temporary name, renamed when complete, never overwritten."""
from __future__ import annotations

import datetime
import os
import pathlib
import shutil
from typing import Optional

from ..core.errors import OutputError

COMPLETE_MARKER = "run.json"  # present only in finished run folders


def default_run_dir(name: str, root="runs") -> pathlib.Path:
    """``runs/NAME-YYYYmmdd-HHMMSS`` (with ``-2``, ``-3``... if taken)."""
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = pathlib.Path(root) / f"{name}-{stamp}"
    candidate, i = base, 2
    while candidate.exists():
        candidate = base.with_name(f"{base.name}-{i}")
        i += 1
    return candidate


class RunFolder:
    """A run's output folder, built in ``.NAME.partial-PID`` beside the final place and renamed at the end.

    A run never overwrites: an existing non-empty folder at ``final`` is refused. If the run fails
    or is interrupted, the partial folder is removed, so no folder that looks complete is left.

    Example:
        >>> with RunFolder(out) as run:            # doctest: +SKIP
        ...     write_json(run.path / "metrics.json", {...})
    """

    def __init__(self, final, keep_failed: bool = False):
        self.final = pathlib.Path(final)
        self.keep_failed = keep_failed
        if self.final.exists() and (not self.final.is_dir() or any(self.final.iterdir())):
            raise OutputError(f"{self.final}: output folder already exists and is not empty; a run never overwrites "
                              "previous results (choose another --out or move the old one away)")
        self.path: Optional[pathlib.Path] = None

    def __enter__(self) -> "RunFolder":
        parent = self.final.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
            self.path = parent / f".{self.final.name}.partial-{os.getpid()}"
            if self.path.exists():
                shutil.rmtree(self.path)
            self.path.mkdir()
        except OSError as exc:
            raise OutputError(f"{self.final}: cannot create the output folder ({exc.strerror or exc})") from None
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            try:
                if self.final.exists():
                    self.final.rmdir()  # empty, checked in __init__
                os.replace(self.path, self.final)
            except OSError as err:
                shutil.rmtree(self.path, ignore_errors=True)
                raise OutputError(f"{self.final}: cannot finish the output folder ({err.strerror or err})") from None
        elif not self.keep_failed:
            shutil.rmtree(self.path, ignore_errors=True)
        return False


def is_run_folder(path) -> bool:
    """Whether ``path`` is a finished run folder (written by :class:`RunFolder` via a pipeline)."""
    path = pathlib.Path(path)
    return path.is_dir() and (path / COMPLETE_MARKER).is_file() and (path / "config.yaml").is_file()
