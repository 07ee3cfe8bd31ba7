"""Pipelines: a validated config in, a complete run folder out.

Each task's module exposes ``run(cfg, out_dir: pathlib.Path, log: logging.Logger) -> dict``; it
reads its inputs, calls the stages, writes its outputs into ``out_dir`` and returns a summary
(what the CLI prints). :func:`execute` wraps it with everything that is the same for all tasks:
the run folder, the resolved config, seeding, threads, the log, and the completion marker.
"""
from __future__ import annotations

import contextlib
import logging
import pathlib
import random
import time
import warnings
from typing import Iterator, Optional

import numpy as np
import torch

from ..config import dump_config
from ..config.loader import pipeline_module
from ..io.files import write_json, write_text
from ..io.run_folder import COMPLETE_MARKER, RunFolder, default_run_dir


@contextlib.contextmanager
def run_log(folder: pathlib.Path, name: str = "run") -> Iterator[logging.Logger]:
    """A logger writing ``folder/run.log`` for the duration of the block (one per run folder)."""
    log = logging.getLogger(f"torchretarget.{name}.{folder.name}")
    log.setLevel(logging.INFO)
    log.propagate = False
    handler = logging.FileHandler(folder / "run.log", encoding="utf-8")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    log.addHandler(handler)
    try:
        yield log
    finally:
        log.removeHandler(handler)
        handler.close()


def write_run_marker(folder: pathlib.Path, **record) -> None:
    """``run.json``: written last, it is what makes a folder a finished run (see ``is_run_folder``).

    ``report.html`` is written just before it, for every task and refinement (torchretarget.report).
    """
    import torchretarget
    from ..report import report_before_marker
    write_json(folder / COMPLETE_MARKER, report_before_marker(folder, {"version": torchretarget.__version__, **record}))


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def execute(cfg, out: Optional[pathlib.Path] = None, extra: Optional[dict] = None) -> tuple:
    """Run ``cfg``'s pipeline into a new run folder; returns ``(run_dir, summary)``."""
    out = pathlib.Path(out) if out is not None else default_run_dir(cfg.name)
    seed_everything(cfg.run.seed)
    if cfg.run.threads:
        torch.set_num_threads(cfg.run.threads)
    module = pipeline_module(cfg.task)
    with RunFolder(out) as folder:
        with run_log(folder.path) as log:
            write_text(folder.path / "config.yaml", dump_config(cfg))
            start = time.perf_counter()
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                summary = module.run(cfg, folder.path, log) or {}
            seconds = time.perf_counter() - start
            for w in caught:  # keep them in the log and in run.json, and still show them to the user
                log.warning("%s", w.message)
                warnings.showwarning(w.message, w.category, w.filename, w.lineno)
            log.info("finished in %.2f s", seconds)
            write_run_marker(folder.path, task=cfg.task, name=cfg.name, seconds=seconds, summary=summary,
                             warnings=[str(w.message) for w in caught], **(extra or {}))
    return out, summary
