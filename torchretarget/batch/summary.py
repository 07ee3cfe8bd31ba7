"""A batch's summary: ``batch.json`` (rewritten atomically after every shot) and the index page over its
finished shots (the report's :func:`~torchretarget.report.write_index`)."""
from __future__ import annotations

import pathlib
from typing import Optional, Sequence

import yaml

from ..core.errors import RetargetError, warn
from ..io.files import write_json
from .runner import FINISHED, SKIPPED, ShotResult, metrics_of

SUMMARY_NAME = "batch.json"
INDEX_NAME = "index.html"


def shot_record(result: ShotResult) -> dict:
    """One shot's entry of ``batch.json``; ``run_folder`` is relative to ``batch.json``'s folder."""
    return {"shot": result.shot.name, "config": str(result.shot.config),
            "grid": {k: yaml.safe_load(v) for k, v in result.shot.grid}, "task": result.task,
            "status": result.status, "seconds": result.seconds,
            "run_folder": result.run_dir.name if result.run_dir is not None else None,
            "metrics": metrics_of(result), "error": result.error}


def write_summary(out: pathlib.Path, results: Sequence[ShotResult], **record) -> pathlib.Path:
    """``out/batch.json``: ``record`` (backend, timings...), the count per status, and one entry per shot."""
    counts = {}
    for r in results:
        counts[r.status] = counts.get(r.status, 0) + 1
    import torchretarget
    return write_json(out / SUMMARY_NAME, {"version": torchretarget.__version__, **record, "counts": counts,
                                           "shots": [shot_record(r) for r in results]})


def write_batch_index(out: pathlib.Path, results: Sequence[ShotResult]) -> Optional[pathlib.Path]:
    """``out/index.html`` over the finished and skipped shots (None when there are none). A page that cannot
    be written is a warning, never the batch's failure."""
    done = [r.run_dir for r in results if r.status in (FINISHED, SKIPPED) and r.run_dir is not None]
    if not done:
        return None
    from ..report import write_index
    try:
        return write_index(done, out / INDEX_NAME)
    except RetargetError as exc:
        warn(f"{out / INDEX_NAME} not written: {exc}")
        return None
