"""Benchmark: shape context + matching + TPS (3 rounds) per frame pair, against OpenCV.

Compares :func:`torchretarget.match.match_shapes` with OpenCV's
``cv2.createShapeContextDistanceExtractor().computeDistance`` (which also runs shape context,
Hungarian matching and 3 TPS rounds, but returns only a distance) on the same 150-point contours
of two consecutive frames of the Kenney walk cycle (a synthetic bent shape when the data is
absent). Prints medians of several repeats, the ratio, and the per-pair time of one batched call
on 99 pairs (a 100-frame clip); the Hungarian rows run the compiled kernels
(:mod:`torchretarget.match.kernels`), the "torch ops" rows the batched torch path they replace
(what Sinkhorn, gradients and GPUs use). The compiled kernels are loaded (or compiled, the first
time) before timing. OpenCV is a benchmark-only dependency:
``pip install "opencv-contrib-python-headless<5"``.

Usage: ``python scripts/bench_shape_context.py [--repeats 7] [--points 150] [--block 10] [--threads N] [--omp-active]``
"""
from __future__ import annotations

import argparse
import os
import pathlib
import statistics
import sys
import time

import numpy as np

if "--omp-active" not in sys.argv:
    # Must be set before torch loads OpenMP. With the default (spinning) policy, torch's threads
    # burn their time slices waiting for each other whenever another process holds a core: on a
    # shared 2-core machine a batched call then ran 10x slower (8.9 s vs 0.75 s, same load).
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import torch  # noqa: E402

from torchretarget.match import match_shapes  # noqa: E402

DATA = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "data" / "cartoon" / "kenney-toon"


def resample_contour(mask: np.ndarray, n: int) -> np.ndarray:
    """Outer contour of a boolean mask, counter-clockwise on screen, n points uniform in arc length, (x, y)."""
    from skimage import measure

    cs = measure.find_contours(np.pad(mask.astype(float), 1), 0.5)
    c = max(cs, key=len)[:, ::-1] - 1.0  # (row, col) -> (x, y), undo the padding
    if np.allclose(c[0], c[-1]):
        c = c[:-1]
    x, y = c[:, 0], c[:, 1]
    if 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0:  # y down: CCW on screen is negative
        c = c[::-1]
    closed = np.vstack([c, c[:1]])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    t = np.linspace(0.0, s[-1], n, endpoint=False)
    return np.stack([np.interp(t, s, closed[:, 0]), np.interp(t, s, closed[:, 1])], axis=1)


def load_pair(n: int):
    f0, f1 = DATA / "maleAdventurer_walk0.png", DATA / "maleAdventurer_walk1.png"
    if f0.exists() and f1.exists():
        import imageio.v3 as iio

        a = resample_contour(iio.imread(f0, mode="RGBA")[..., 3] > 127, n)
        b = resample_contour(iio.imread(f1, mode="RGBA")[..., 3] > 127, n)
        return a, b, f"{f0.name} -> {f1.name}"
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    r = 40 + 12 * np.cos(5 * t)
    a = np.stack([64 + r * np.cos(t), 64 - r * np.sin(t)], 1)
    ang = 0.004 * (a[:, 0] - 64)  # bend: rotate about the centre by an angle growing with x
    b = np.stack([64 + (a[:, 0] - 64) * np.cos(ang) - (a[:, 1] - 64) * np.sin(ang),
                  64 + (a[:, 0] - 64) * np.sin(ang) + (a[:, 1] - 64) * np.cos(ang)], 1)
    return a, b, "synthetic star and its bent copy (Kenney frames absent)"


def interleaved_medians(fns: dict, repeats: int, block: int = 1) -> dict:
    """Median wall and CPU (process, all threads) time per call of each function.

    Every repeat runs each function in turn, ``block`` calls back to back (the per-call mean of
    the block is one sample): interleaving keeps the comparison fair when the machine's load
    changes, and a block of calls on the same input is what OpenCV's timing loop measures too.
    CPU time is less sensitive to waiting for a busy core than wall time.
    """
    for fn in fns.values():
        fn()  # warm-up
    wall = {k: [] for k in fns}
    cpu = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            c0, t0 = time.process_time(), time.perf_counter()
            for _ in range(block):
                fn()
            wall[k].append((time.perf_counter() - t0) / block)
            cpu[k].append((time.process_time() - c0) / block)
    return {k: (statistics.median(wall[k]), statistics.median(cpu[k])) for k in fns}


_OPENCV_CHILD = r"""
import statistics, sys, time
import numpy as np
import cv2
a, b = np.load(sys.argv[1]), np.load(sys.argv[2])
repeats = int(sys.argv[3])
# Our default bins (OpenCV's own default is 4 x 12 with inner radius 0.2: about the same time),
# 3 iterations and a TPS transformer like ours.
ext = cv2.createShapeContextDistanceExtractor(nAngularBins=12, nRadialBins=5, innerRadius=0.125, outerRadius=2.0,
                                              iterations=3)
ca, cb = a.astype(np.float32).reshape(-1, 1, 2), b.astype(np.float32).reshape(-1, 1, 2)
d = ext.computeDistance(ca, cb)  # warm-up
wall, cpu = [], []
for _ in range(repeats):
    c0, t0 = time.process_time(), time.perf_counter()
    ext.computeDistance(ca, cb)
    wall.append(time.perf_counter() - t0)
    cpu.append(time.process_time() - c0)
print(statistics.median(wall), statistics.median(cpu), d, cv2.__version__)
"""


def time_opencv(a: np.ndarray, b: np.ndarray, repeats: int):
    """(wall, CPU, distance, version) of OpenCV's computeDistance, measured in a child process.

    A child process keeps OpenCV's worker threads (which keep spinning after a call) from
    competing with torch's threads while ours are timed.
    """
    import subprocess
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        pa, pb = pathlib.Path(tmp) / "a.npy", pathlib.Path(tmp) / "b.npy"
        np.save(pa, a)
        np.save(pb, b)
        out = subprocess.run([sys.executable, "-c", _OPENCV_CHILD, str(pa), str(pb), str(repeats)],
                             capture_output=True, text=True, check=True).stdout.split()
    return float(out[0]), float(out[1]), float(out[2]), out[3]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--points", type=int, default=150)
    ap.add_argument("--pairs", type=int, default=99, help="pairs in the batched call (a clip of pairs+1 frames)")
    ap.add_argument("--block", type=int, default=10,
                    help="single-pair calls back to back per sample, as in OpenCV's loop (default 10)")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    ap.add_argument("--omp-active", action="store_true",
                    help="keep OpenMP's default spinning wait policy (default here: OMP_WAIT_POLICY=PASSIVE)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    import importlib.util

    if importlib.util.find_spec("cv2") is None:
        print('OpenCV is missing: pip install "opencv-contrib-python-headless<5" to run this benchmark '
              "(benchmark-only, not a dependency of torchretarget). Nothing measured.")
        return 0

    a, b, what = load_pair(args.points)
    src = torch.tensor(a, dtype=torch.float32)[None]
    dst = torch.tensor(b, dtype=torch.float32)[None]
    # A clip: the same pair repeated with small jitter, all pairs in one call.
    g = torch.Generator().manual_seed(0)
    P = args.pairs
    srcs = src.expand(P, -1, -1) + 0.3 * torch.randn(P, args.points, 2, generator=g)
    dsts = dst.expand(P, -1, -1) + 0.3 * torch.randn(P, args.points, 2, generator=g)
    single = {"hungarian 5x12": {}, "hungarian 8x4 (paper)": dict(n_radial=8, n_angular=4),
              "hungarian 5x12, torch ops": dict(torch_ops=True), "sinkhorn 5x12": dict(method="sinkhorn")}
    batched = {"hungarian 5x12": {}, "hungarian 8x4 (paper)": dict(n_radial=8, n_angular=4),
               "hungarian 5x12, torch ops": dict(torch_ops=True)}

    def call(s_, d_, kw):
        kw = dict(kw)
        return match_shapes(s_, d_, backend="torch" if kw.pop("torch_ops", False) else "auto", **kw)

    # OpenCV before and after ours (the machine's load drifts); the median of the two runs' medians.
    cv_before = time_opencv(a, b, args.repeats)
    t = interleaved_medians({k: (lambda kw=kw: call(src, dst, kw)) for k, kw in single.items()}, args.repeats,
                            block=args.block)
    t_b = interleaved_medians({k: (lambda kw=kw: call(srcs, dsts, kw)) for k, kw in batched.items()},
                              max(3, args.repeats // 2))
    cv_after = time_opencv(a, b, args.repeats)
    t_cv, c_cv = (cv_before[0] + cv_after[0]) / 2, (cv_before[1] + cv_after[1]) / 2
    print(f"pair: {what}; {args.points} points; torch {torch.__version__}, {torch.get_num_threads()} threads; "
          f"OpenCV {cv_before[3]} (own process); OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', 'default')}; "
          f"medians of {args.repeats}")
    print(f"  OpenCV wall before/after ours: {cv_before[0] * 1e3:.2f} / {cv_after[0] * 1e3:.2f} ms")
    print(f"  {'':<62} {'wall':>9} {'ratio':>7}   {'CPU':>9} {'ratio':>7}   (ratio = OpenCV / ours, per pair)")
    print(f"  {'OpenCV computeDistance, 5x12 (distance only)':<62} {t_cv * 1e3:7.2f}ms {'':>7}   {c_cv * 1e3:7.2f}ms")
    for k in single:
        w, c = t[k]
        print(f"  {'match_shapes, 1 pair, ' + k:<62} {w * 1e3:7.2f}ms {t_cv / w:6.1f}x   "
              f"{c * 1e3:7.2f}ms {c_cv / c:6.1f}x")
    for k, (w, c) in t_b.items():
        print(f"  {f'match_shapes, {P} pairs batched, ' + k:<62} {w / P * 1e3:7.2f}ms {t_cv / (w / P):6.1f}x   "
              f"{c / P * 1e3:7.2f}ms {c_cv / (c / P):6.1f}x   ({w:.2f} s wall for the clip)")
    r = match_shapes(src, dst)
    print(f"  correspondences returned: {int((r.indices >= 0).sum())}/{args.points} inliers, "
          f"mean chi2 {float(r.cost[0]):.3f}; OpenCV distance {cv_before[2]:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
