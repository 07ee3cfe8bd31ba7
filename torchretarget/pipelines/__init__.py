"""Pipelines: a validated config in, a complete run folder out.

Each task's module exposes ``run(cfg, out_dir: pathlib.Path, log: logging.Logger) -> dict``; it
reads its inputs, calls the stages, writes its outputs into ``out_dir`` and returns a summary
(what the CLI prints). :func:`execute` wraps it with everything that is the same for all tasks:
the run folder, the resolved config, seeding, threads, the log, and the completion marker.
"""
from __future__ import annotations

import logging
import pathlib
import random
import time
import warnings
from typing import Optional

import numpy as np
import torch

from ..config import dump_config
from ..config.loader import pipeline_module
from ..io.files import write_json, write_text
from ..io.run_folder import COMPLETE_MARKER, RunFolder, default_run_dir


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
        log = logging.getLogger(f"torchretarget.run.{folder.path.name}")
        log.setLevel(logging.INFO)
        log.propagate = False
        handler = logging.FileHandler(folder.path / "run.log", encoding="utf-8")
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
        log.addHandler(handler)
        try:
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
            import torchretarget
            write_json(folder.path / COMPLETE_MARKER, {
                "task": cfg.task, "name": cfg.name, "seconds": seconds, "version": torchretarget.__version__,
                "summary": summary, "warnings": [str(w.message) for w in caught], **(extra or {})})
        finally:
            log.removeHandler(handler)
            handler.close()
    return out, summary
