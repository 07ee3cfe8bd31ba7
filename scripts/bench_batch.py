"""Benchmark: four small shots through `torchretarget batch` on a local Ray vs one after another (issue 17).

The shots: the built-in synthetic rig recovery (its "Bend" clip, ``--frames`` frames) x a grid of four
``recovery.wu`` values. Reference: the same batch with ``--no-ray`` (the shots one after another in this
process, torch's default threads). Ray: a local Ray on ``--workers`` CPUs, one torch thread per shot; its
wall time counts from ``ray.init`` to ``ray.shutdown``, and ``ray.init`` (Ray's start-up) is also printed
apart, as is the wall time without it. Rounds alternate (reference, Ray, reference, Ray...) and every
round writes into a fresh folder, so no shot is skipped; ratios come from this run only.
``--ray-niceness`` adds, per round, Ray with its own default worker priority (nice 15; the batch's
local Ray uses nice 0).

    python scripts/bench_batch.py [--frames 30] [--fps 30] [--workers 2] [--rounds 2] [--ray-niceness]
"""
from __future__ import annotations

import argparse
import os
import pathlib
import statistics
import tempfile
import time

CONFIG = """task: rig_recovery
name: bench
desired:
  animation: Bend
  fps: {fps}
  stop: {frames}
output:
  glb: false
  curves: false
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=30, help="frames per shot")
    ap.add_argument("--fps", type=float, default=30.0, help="sampling rate of the 2 s clip (more frames: raise it)")
    ap.add_argument("--workers", type=int, default=2, help="CPUs of the local Ray")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--ray-niceness", action="store_true",
                    help="also run Ray with its own default worker priority (nice 15) in every round")
    args = ap.parse_args()

    from torchretarget.batch import run_batch

    tmp = pathlib.Path(tempfile.mkdtemp(prefix="bench_batch-"))
    config = tmp / "shot.yaml"
    config.write_text(CONFIG.format(frames=args.frames, fps=args.fps))
    grid = ["recovery.wu=1000,2000,5000,10000"]
    print(f"4 shots of {args.frames} frames (synthetic rig recovery), {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.2f}")

    sequential, ray_wall, ray_start = [], [], []
    for r in range(args.rounds):
        t = time.perf_counter()
        outcome = run_batch([str(config)], tmp / f"seq-{r}", grids=grid, use_ray=False)
        sequential.append(time.perf_counter() - t)
        assert not outcome.failed and outcome.backend == "sequential", outcome.failed
        t = time.perf_counter()
        outcome = run_batch([str(config)], tmp / f"ray-{r}", grids=grid, workers=args.workers)
        ray_wall.append(time.perf_counter() - t)
        ray_start.append(outcome.ray_startup_seconds)
        assert not outcome.failed and outcome.backend == "ray", outcome.failed
        if args.ray_niceness:
            os.environ["RAY_worker_niceness"] = "15"
            t = time.perf_counter()
            outcome = run_batch([str(config)], tmp / f"nice15-{r}", grids=grid, workers=args.workers)
            del os.environ["RAY_worker_niceness"]
            nice15 = time.perf_counter() - t
            assert not outcome.failed, outcome.failed
            print(f"round {r + 1}: Ray with nice 15 workers {nice15:.1f} s (ray.init "
                  f"{outcome.ray_startup_seconds:.1f} s), {nice15 / ray_wall[-1]:.2f}x the time of nice 0")
        print(f"round {r + 1}: one after another {sequential[-1]:.1f} s | Ray {ray_wall[-1]:.1f} s "
              f"(ray.init {ray_start[-1]:.1f} s, without it {ray_wall[-1] - ray_start[-1]:.1f} s) | "
              f"ratio {sequential[-1] / ray_wall[-1]:.2f}x, without start-up "
              f"{sequential[-1] / (ray_wall[-1] - ray_start[-1]):.2f}x")
    seq, wall, start = (statistics.median(v) for v in (sequential, ray_wall, ray_start))
    print(f"median: one after another {seq:.1f} s, Ray {wall:.1f} s (start-up {start:.1f} s): "
          f"{seq / wall:.2f}x with the start-up, {seq / (wall - start):.2f}x without; "
          f"load average now {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
