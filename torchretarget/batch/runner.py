"""Running the shots of a batch: on Ray (local or a cluster) or one after another in this process.

Both backends run :func:`run_shot` (``execute`` on the config ``torchretarget run`` would load) and
hand each result to the same callback; the driver decides before anything runs which shots are
already done (resume) or cannot load (failed), see :func:`plan`.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import os
import pathlib
import time
from typing import Callable, List, Optional, Sequence

import yaml

from ..config import dump_config, load_run_config
from ..core.errors import ConfigError, RetargetError
from ..io.run_folder import is_run_folder
from .shots import Shot

# Memory declared to Ray per task kind (MiB): the peak of a typical run of that kind with room to spare, so
# that a node does not take more shots than its memory holds. A kind not listed (a task added later) gets
# the default. Requests above the cluster's whole memory are lowered to it (else Ray waits forever).
TASK_MEMORY_MB = {"cartoon": 1536, "deformation_transfer": 2048, "rig_recovery": 1024, "rig_retarget": 3072}
DEFAULT_MEMORY_MB = 2048

NICENESS = "RAY_worker_niceness"  # Ray's setting of its workers' nice value (default 15)

FINISHED, SKIPPED, FAILED, CANCELLED, PENDING = "finished", "skipped", "failed", "cancelled", "pending"


def task_memory(task: str) -> int:
    """Bytes of memory one shot of ``task`` declares to Ray."""
    return TASK_MEMORY_MB.get(task, DEFAULT_MEMORY_MB) * 2 ** 20


@dataclasses.dataclass
class ShotResult:
    """What became of a shot; ``run_dir`` is set for finished and skipped shots, ``error`` for failed ones
    (the text after ``error:`` that ``torchretarget run`` would print)."""
    shot: Shot
    status: str = PENDING
    seconds: Optional[float] = None
    run_dir: Optional[pathlib.Path] = None
    error: Optional[str] = None
    task: Optional[str] = None
    metrics: Optional[dict] = None  # key metrics of its metrics.json, read once (batch.json is rewritten per shot)


@dataclasses.dataclass
class Job:
    """A shot that will run: its resolved config and its folder."""
    result: ShotResult
    cfg: object
    folder: pathlib.Path


def error_text(exc: BaseException) -> str:
    """The CLI's ``error:`` text for our errors; the exception's type and message for any other."""
    return str(exc) if isinstance(exc, RetargetError) else f"{type(exc).__name__}: {exc}"


def _differences(a, b, prefix: str = "") -> List[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for key in list(a) + [k for k in b if k not in a]:
            out += _differences(a.get(key), b.get(key), f"{prefix}{key}.")
        return out
    return [] if a == b else [prefix.rstrip(".")]


def plan(shots: Sequence[Shot], out: pathlib.Path) -> tuple:
    """``(results, jobs)``: a result per shot (skipped and failed ones decided here) and the shots to run.

    A shot's config is what ``torchretarget run CONFIG --no-progress --set ...`` loads. Its folder ``out/NAME``:
    absent (or empty) runs; a finished run folder (``run.json`` written last) with the same resolved config
    is skipped; one with another resolved config, or anything else there, fails the shot: a batch never
    overwrites (an interrupted shot leaves no folder at that name, so it simply runs again).
    """
    results, jobs = [], []
    for shot in shots:
        result = ShotResult(shot)
        results.append(result)
        folder = out / shot.name
        try:
            cfg = load_run_config(shot.config, list(shot.overrides) + ["run.progress=false"])
            result.task = cfg.task
            if folder.exists() and (not folder.is_dir() or any(folder.iterdir())):
                if not is_run_folder(folder):
                    raise ConfigError(f"{folder}: exists and is not a finished run folder; a batch never overwrites "
                                      "it (move it away, or choose another --out)")
                previous = yaml.safe_load((folder / "config.yaml").read_text(encoding="utf-8"))
                changed = _differences(previous, yaml.safe_load(dump_config(cfg)))
                if changed:
                    raise ConfigError(f"{folder}: a finished run with another resolved config is there (differs at "
                                      f"{', '.join(changed[:5])}{' ...' if len(changed) > 5 else ''}); a batch never "
                                      "overwrites it (move it away, or choose another --out)")
                result.status, result.run_dir, result.seconds = SKIPPED, folder, 0.0
                continue
        except Exception as exc:  # noqa: BLE001 -- a shot that cannot load is that shot's failure only
            result.status, result.error, result.seconds = FAILED, error_text(exc), 0.0
            continue
        jobs.append(Job(result, cfg, folder))
    return results, jobs


def run_shot(cfg, folder: str, threads: Optional[int]) -> dict:
    """One shot, on whichever process runs it: ``execute`` (what ``torchretarget run`` calls) with ``threads``
    torch threads (None: torch's default; a config's own ``run.threads`` still wins inside the run).
    Returns ``{"status", "seconds", "error"}``; only an interruption escapes."""
    from ..core.threads import torch_threads
    from ..pipelines import execute

    start = time.perf_counter()
    try:
        with torch_threads(threads):
            execute(cfg, pathlib.Path(folder))
        return {"status": FINISHED, "seconds": time.perf_counter() - start, "error": None}
    except Exception as exc:  # noqa: BLE001 -- isolation: a failing shot must not stop the others
        return {"status": FAILED, "seconds": time.perf_counter() - start, "error": error_text(exc)}


def _record(job: Job, outcome: dict) -> None:
    job.result.status, job.result.seconds, job.result.error = outcome["status"], outcome["seconds"], outcome["error"]
    job.result.run_dir = job.folder if outcome["status"] == FINISHED else None


def run_sequential(jobs: Sequence[Job], threads: Optional[int], done: Callable[[Job], None]) -> None:
    """The shots one after another in this process. Ctrl-C: the running shot leaves nothing, the rest are
    marked cancelled, and the KeyboardInterrupt goes on."""
    for i, job in enumerate(jobs):
        try:
            _record(job, run_shot(job.cfg, str(job.folder), threads))
        except KeyboardInterrupt:
            for rest in jobs[i:]:
                rest.result.status = CANCELLED
            raise
        done(job)


def ray_init(address: Optional[str], workers: Optional[int]) -> float:
    """Start a local Ray (``address`` None: ``workers`` or every CPU) or join the cluster at ``address``;
    returns the seconds it took. Worker output stays in Ray's logs: each run keeps its own in run.log."""
    import ray

    start = time.perf_counter()
    if address is None:
        # the local workers import this very torchretarget (a checkout run without installing it too)
        here = str(pathlib.Path(__file__).resolve().parents[2])
        path = os.pathsep.join([here] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])
        # Ray starts its workers at nice 15 (to keep its own processes responsive); a shot is the user's
        # foreground work, as with `run`: nice 0, unless RAY_worker_niceness says otherwise.
        nice = os.environ.get(NICENESS)
        os.environ[NICENESS] = nice if nice is not None else "0"  # the raylet that ray.init starts reads it
        try:
            # address="local": always a new local Ray, never a cluster that `ray start` left on this machine
            ray.init(address="local", num_cpus=workers or os.cpu_count(), include_dashboard=False, log_to_driver=False,
                     logging_level=logging.WARNING, runtime_env={"env_vars": {"PYTHONPATH": path}})
        finally:
            if nice is None:
                del os.environ[NICENESS]
    else:
        try:
            ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
        except (ConnectionError, RuntimeError, ValueError) as exc:  # Ray's ways of saying "no cluster there"
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ConfigError(f"--ray {address}: expected a Ray cluster to join, got none ({first})") from None
    return time.perf_counter() - start


def run_ray(jobs: Sequence[Job], threads: Optional[int], done: Callable[[Job], None],
            max_in_flight: Optional[int] = None, poll: float = 0.5) -> None:
    """The shots as Ray tasks (Ray already initialised): one CPU each, the memory of their task kind, no
    retries (a shot that crashed its worker is a failed shot); at most ``max_in_flight`` submitted at once
    (None: all, Ray queues them). Ctrl-C cancels every shot not done (a running one gets a
    KeyboardInterrupt, so its run folder is removed), marks them cancelled and re-raises."""
    import ray

    total = ray.cluster_resources().get("memory")
    task = ray.remote(run_shot)
    pending, in_flight = list(jobs), {}
    try:
        while pending or in_flight:
            while pending and len(in_flight) < (max_in_flight or len(jobs)):
                job = pending.pop(0)
                memory = task_memory(job.result.task)
                memory = int(min(memory, total)) if total else memory
                ref = task.options(num_cpus=1, memory=memory, max_retries=0, name=job.result.shot.name).remote(
                    job.cfg, str(job.folder.resolve()), threads)
                in_flight[ref] = job
            # a short timeout so that the driver sees Ctrl-C between waits
            ready, _ = ray.wait(list(in_flight), num_returns=1, timeout=poll)
            for ref in ready:
                job = in_flight.pop(ref)
                try:
                    outcome = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 -- the worker died (memory, signal): this shot fails
                    outcome = {"status": FAILED, "seconds": None, "error": error_text(exc).splitlines()[0]}
                _record(job, outcome)
                done(job)
    except KeyboardInterrupt:
        try:
            for ref in in_flight:
                ray.cancel(ref)
            if in_flight:  # let the interrupted shots remove their partial folders
                ray.wait(list(in_flight), num_returns=len(in_flight), timeout=10)
        except Exception:  # noqa: BLE001 -- a terminal's Ctrl-C may have stopped Ray's own processes too
            pass
        for job in list(in_flight.values()) + pending:
            job.result.status = CANCELLED
        raise


def ray_available() -> bool:
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def metrics_of(result: ShotResult) -> dict:
    """The key metrics (report.KEY_METRICS) of a finished or skipped shot's ``metrics.json``, read on first
    use and kept on the result (a finished run's metrics.json is never rewritten)."""
    if result.metrics is None and result.run_dir is not None:
        result.metrics = _read_metrics(result)
    return result.metrics or {}


def _read_metrics(result: ShotResult) -> dict:
    from ..report import key_metric_values

    path = result.run_dir / "metrics.json" if result.run_dir is not None else None
    if path is None or not path.is_file():
        return {}
    try:
        return key_metric_values(result.task or "", json.loads(path.read_text(encoding="utf-8")))
    except (OSError, ValueError):
        return {}
