"""Batches: many configs (x a grid of overrides), each shot one ``torchretarget run``, on Ray or one after another.

:func:`run_batch` is what ``torchretarget batch`` calls: :mod:`.shots` expands configs x grid, :mod:`.runner`
decides what is done or broken (:func:`~.runner.plan`) and runs the rest (Ray: local or a cluster; or
sequentially in this process), :mod:`.summary` writes ``batch.json`` and the index page. Usage and
choices: docs/batch.md.
"""
from __future__ import annotations

import dataclasses
import datetime
import pathlib
import sys
import time
from typing import Callable, List, Optional, Sequence

from ..core.errors import ConfigError, OutputError
from .runner import (CANCELLED, FAILED, FINISHED, PENDING, SKIPPED, TASK_MEMORY_MB, ShotResult, plan, ray_available,
                     ray_init, run_ray, run_sequential, task_memory)
from .shots import Shot, expand_shots, parse_grid
from .summary import write_batch_index, write_summary

__all__ = ["BatchOutcome", "Shot", "ShotResult", "TASK_MEMORY_MB", "expand_shots", "parse_grid", "positive_int",
           "print_line", "run_batch", "task_memory"]

DEFAULT_OUT = pathlib.Path("runs") / "batch"  # fixed, so that running the same command again resumes


@dataclasses.dataclass
class BatchOutcome:
    """What :func:`run_batch` did: a result per shot, the backend (``"ray"`` or ``"sequential"``), where
    ``batch.json`` and the index page went, Ray's start-up seconds, and whether Ctrl-C stopped it."""
    results: List[ShotResult]
    backend: str
    summary: pathlib.Path
    index: Optional[pathlib.Path]
    ray_startup_seconds: Optional[float] = None
    interrupted: bool = False

    @property
    def failed(self) -> List[ShotResult]:
        return [r for r in self.results if r.status == FAILED]


def positive_int(value, name: str) -> Optional[int]:
    """``value`` (an int or its text; None stays None) as an int >= 1, else a ConfigError naming ``name``."""
    if value is None:
        return None
    try:
        number = int(str(value).strip())
    except ValueError:
        number = None
    if number is None or number < 1:
        raise ConfigError(f"{name}: expected a positive integer, got {value!r}")
    return number


def print_line(text: str, err: bool = False) -> None:
    """The CLI's ``echo`` for :func:`run_batch`: a line on stdout (stderr for errors) that keeps tqdm's bar whole."""
    from tqdm.auto import tqdm
    tqdm.write(text, file=sys.stderr if err else sys.stdout)


def run_batch(configs: Sequence[str], out=None, overrides: Sequence[str] = (), grids: Sequence[str] = (),
              address: Optional[str] = None, workers=None, threads=None, use_ray: bool = True,
              progress: bool = False, echo: Optional[Callable[..., None]] = None) -> BatchOutcome:
    """Run every config x grid combination, each as ``torchretarget run`` would, into ``out/SHOT``.

    Args:
        configs: config files or glob patterns (expanded here, sorted; ``**`` recurses).
        out: the batch folder (default ``runs/batch``): the shots' run folders, ``batch.json``, ``index.html``.
        overrides: ``KEY=VALUE`` for every shot (``--set``); ``grids``: ``KEY=V1,V2`` each (``--grid``).
        address: a Ray cluster to join (``"auto"``, ``"ray://host:10001"``...); None: a local Ray on
            ``workers`` CPUs (default every CPU), shut down at the end.
        workers: local Ray's CPUs; on a cluster, the most shots submitted at once.
        threads: torch threads per shot (default 1 on Ray, torch's default when sequential).
        use_ray: False (``--no-ray``), or Ray not installed: the shots run one after another here.
        progress: a tqdm bar over the shots on stderr (the API draws none unless asked; the CLI does).
        echo: ``echo(text, err=False)`` receives one line per shot (and the backend line); None: silent
            (the CLI passes :func:`print_line`).

    Returns:
        BatchOutcome. Failed shots do not raise: they are in ``outcome.failed``, with their error text.

    Raises:
        ConfigError: bad arguments: a glob matching nothing, a bad ``--grid``, ``workers`` or ``threads``
            below 1, ``address`` without Ray installed or with ``use_ray`` False.
        OutputError: ``out`` cannot be created.
    """
    echo = echo or (lambda *a, **k: None)
    workers, threads = positive_int(workers, "--workers"), positive_int(threads, "--threads")
    if address is not None and not use_ray:
        raise ConfigError(f"--ray {address}: expected Ray to be used, got --no-ray as well")
    shots = expand_shots(configs, overrides, grids)
    out = pathlib.Path(out) if out is not None else DEFAULT_OUT
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{out}: cannot create the batch folder ({exc.strerror or exc})") from None
    start, started = time.perf_counter(), datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    results, jobs = plan(shots, out)
    for r in results:
        if r.status == SKIPPED:
            echo(f"skipped {r.shot.name}: {r.run_dir} is finished, with the same resolved config")
        elif r.status == FAILED:
            echo(f"error: {r.shot.name}: {r.error}", err=True)

    backend = "ray" if use_ray and ray_available() else "sequential"
    if address is not None and backend != "ray":
        raise ConfigError(f"--ray {address}: Ray is not installed (pip install 'torchretarget[batch]')")
    if backend == "sequential" and jobs:
        why = "--no-ray" if not use_ray else "Ray is not installed (pip install 'torchretarget[batch]')"
        echo(f"{why}: running {len(jobs)} shot(s) one after another in this process")
    record = {"started": started, "backend": backend, "ray_address": address, "workers": workers,
              "threads": threads if threads is not None else (1 if backend == "ray" else None)}
    startup = None

    from tqdm.auto import tqdm
    bar = tqdm(total=len(shots), initial=len(shots) - len(jobs), desc="batch", unit="shot", disable=not progress,
               file=sys.stderr)

    def done(job) -> None:
        r = job.result
        bar.update(1)
        if r.status == FINISHED:
            echo(f"finished {r.shot.name} in {r.seconds:.1f} s: {r.run_dir}")
        else:
            echo(f"error: {r.shot.name}: {r.error}", err=True)
        write_summary(out, results, **record, seconds=time.perf_counter() - start)

    interrupted = False
    try:
        if backend == "ray" and jobs:
            import ray
            joined = ray.is_initialized()  # the caller's own Ray session: used, left running
            startup = 0.0 if joined else ray_init(address, workers)
            try:
                run_ray(jobs, threads or 1, done, max_in_flight=workers if address is not None else None)
            finally:
                if not joined:
                    ray.shutdown()  # a local Ray stops; a cluster only loses this driver
        elif jobs:
            run_sequential(jobs, threads, done)
    except KeyboardInterrupt:
        interrupted = True
        for r in results:  # Ctrl-C before a backend marked them (during Ray's start, say)
            if r.status == PENDING:
                r.status = CANCELLED
    finally:
        bar.close()
    summary = write_summary(out, results, **record, ray_startup_seconds=startup, seconds=time.perf_counter() - start,
                            interrupted=interrupted)
    index = write_batch_index(out, results)
    if interrupted:
        n = sum(r.status == CANCELLED for r in results)
        echo(f"interrupted: {n} shot(s) cancelled; finished shots are kept (the same command again skips them)",
             err=True)
    return BatchOutcome(results, backend, summary, index, startup, interrupted)

