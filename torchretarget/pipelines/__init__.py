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
from ..config.common import check_device
from ..config.loader import pipeline_module
from ..core.errors import warn
from ..core.threads import torch_threads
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


class RunContext:
    """What a run's body sees: its folder (``path``, still under its temporary name), its ``log``, and
    :meth:`finish`, which says what ``run.json`` records besides the warnings and the seconds."""

    def __init__(self, path: pathlib.Path, log: logging.Logger):
        self.path, self.log, self.record = path, log, None

    def finish(self, **record) -> None:
        self.record = record


@contextlib.contextmanager
def run_context(out: pathlib.Path, log_name: str = "run", threads: Optional[int] = None,
                start: Optional[float] = None) -> Iterator[RunContext]:
    """The one frame of every run and refinement: a new run folder, its ``run.log``, torch's threads for
    the block (restored after it), the warnings raised in the block (kept in the log and ``run.json``
    and still shown), and ``run.json`` (the completion marker) written last from what the body passed to
    :meth:`RunContext.finish`. ``seconds`` counts from ``start`` (default: entering the block).
    A failure (or Ctrl-C) inside the block leaves no folder (see :class:`RunFolder`)."""
    start = time.perf_counter() if start is None else start
    with RunFolder(out) as folder, run_log(folder.path, log_name) as log, torch_threads(threads):
        ctx = RunContext(folder.path, log)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            yield ctx
        seconds = time.perf_counter() - start
        for w in caught:  # keep them in the log and in run.json, and still show them to the user
            log.warning("%s", w.message)
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)
        log.info("finished in %.2f s", seconds)
        if ctx.record is None:
            raise RuntimeError("run_context: the block did not call finish()")
        write_run_marker(folder.path, **{"seconds": seconds, **ctx.record,
                                         "warnings": [str(w.message) for w in caught]})


# Where each task's stages run when run.device names an accelerator, and why (docs/rigs.md, "Devices"):
# this version runs every stage on the CPU, and a run on another device records this in run.json.
CPU_STAGES = {
    "cartoon": "foreground and contours (scikit-image traces numpy masks), shape-context matching (the "
               "compiled numba kernels; torch's path, which follows its input's device, still assigns with "
               "scipy's Hungarian solver on the CPU), TPS fits (float64 LAPACK solves of 150-point systems), "
               "the mesh, ARAP (scipy's sparse factorisations: ARAPDeformer solves on the CPU whatever its "
               "input's device) and rendering (numpy)",
    "deformation_transfer": "correspondence and deformation transfer (scipy sparse factorisations and solves, "
                            "numpy inside)",
    "motion_to_drawing": "the BVH read, mapping and projection (numpy), the mesh, ARAP (scipy's sparse "
                         "factorisations) and rendering (numpy)",
    "rig_recovery": "rig recovery (Rig.to and recover_rig_params allocate on the rig's device, but the pipeline "
                    "does not move the rig: it has not been run on a GPU)",
    "rig_retarget": "deformation transfer (scipy sparse factorisations and solves) and rig recovery (Rig.to and "
                    "recover_rig_params allocate on the rig's device, but the pipeline does not move the rig: it "
                    "has not been run on a GPU)",
}


def device_warning(cfg) -> None:
    """Warn (recorded in ``run.json``) which stages stay on the CPU when ``run.device`` is not the CPU."""
    if cfg.run.device == "cpu":
        return
    stages = CPU_STAGES.get(cfg.task, "every stage (this task has not been written for a device)")
    warn(f"run.device={cfg.run.device!r}: task {cfg.task} runs on the CPU in this version: {stages}")


def execute(cfg, out: Optional[pathlib.Path] = None, extra: Optional[dict] = None) -> tuple:
    """Run ``cfg``'s pipeline into a new run folder; returns ``(run_dir, summary)``.

    Raises:
        ConfigError: ``run.device`` names a device this machine lacks (before any folder is made).
    """
    out = pathlib.Path(out) if out is not None else default_run_dir(cfg.name)
    check_device(cfg.run.device)
    seed_everything(cfg.run.seed)
    module = pipeline_module(cfg.task)
    with run_context(out, threads=cfg.run.threads) as ctx:
        device_warning(cfg)
        write_text(ctx.path / "config.yaml", dump_config(cfg))
        start = time.perf_counter()
        summary = module.run(cfg, ctx.path, ctx.log) or {}
        ctx.finish(task=cfg.task, name=cfg.name, seconds=time.perf_counter() - start, summary=summary,
                   **(extra or {}))
    return out, summary
