"""Benchmark: horse (8,431 V) onto camel (21,887 V) with Sumner's data.

Prints the correspondence time (target < 30 s), the per-frame solve of DeformationTransfer (Schur-
reduced, symmetric-ordered factor reused) against a plain ``scipy.sparse.linalg.splu``
back-substitution of the same full system measured side by side (target: ratio >= 1), and 100
frames (the 10 poses cycled) end to end (target < 5 s); and (issue 13) the 10 horse poses onto the
camel, correspondence included, against the plain scipy implementation of Sumner and Popovic in
``scripts/plain_transfer.py`` run beside it (target: ours >= 3x faster), with the two results'
mean vertex distance. The machine is shared: numbers are noisy; each timing is the best of a few
repeats.

    python scripts/bench_transfer.py [--data ../shared/data] [--frames 100] [--plain-only]
"""
from __future__ import annotations

import argparse
import os
import pathlib
import time
import warnings

import numpy as np
import scipy.sparse.linalg as spla
import torch

from torchretarget.core.errors import RetargetWarning
from torchretarget.io.mesh import load_mesh, load_mesh_sequence
from torchretarget.transfer import DeformationTransfer, TransferWeights, correspond, load_markers


def best(fn, repeats=3):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out


def against_plain(sv, sf, poses, tv, tf, markers, repeats: int) -> None:
    """The 10 poses, correspondence included: ours (w5 = 0, a pose set) against plain_transfer.py."""
    import sys
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
    import plain_transfer

    from torchretarget.transfer import deformation_transfer
    svn, sfn, tvn, tfn = sv.double().numpy(), sf.numpy(), tv.double().numpy(), tf.numpy()
    pn, mn = [p.double().numpy() for p in poses], markers.numpy()

    def ours():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RetargetWarning)
            return deformation_transfer(sv, poses, sf, tv, tf, markers, progress=False).double().numpy()

    def plain():
        return plain_transfer.transfer_poses(svn, sfn, tvn, tfn, mn, pn)[0]

    t_plain, t_ours, c_plain, c_ours = [], [], [], []
    for _ in range(repeats):  # interleaved, so both see the same load
        c = time.process_time()
        t, a = best(plain, 1)
        c_plain.append(time.process_time() - c)
        t_plain.append(t)
        c = time.process_time()
        t, b = best(ours, 1)
        c_ours.append(time.process_time() - c)
        t_ours.append(t)
    diag = float(np.linalg.norm(tvn.max(0) - tvn.min(0)))
    d = [float(np.linalg.norm((x - x.mean(0)) - (y - y.mean(0)), axis=1).mean()) / diag for x, y in zip(a, b)]
    ratio = min(t_plain) / min(t_ours)
    print(f"{len(pn)} poses, correspondence included: plain scipy (scripts/plain_transfer.py) {min(t_plain):.2f} s, "
          f"ours {min(t_ours):.2f} s (best of {repeats}; all: plain {', '.join(f'{t:.2f}' for t in t_plain)}, ours "
          f"{', '.join(f'{t:.2f}' for t in t_ours)}) -> ours {ratio:.2f}x faster (target >= 3x: "
          f"{'met' if ratio >= 3 else 'NOT met'}); mean vertex distance after centring {100 * max(d):.3f} % of the "
          f"diagonal at most")
    # CPU seconds of this process: less sensitive than wall time to other jobs on a shared machine
    print(f"CPU time (this process, all threads): plain {min(c_plain):.2f} s, ours {min(c_ours):.2f} s (best of "
          f"{repeats}) -> {min(c_plain) / min(c_ours):.2f}x")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"(load average {load:.1f} on {os.cpu_count()} CPUs; ours' first run includes loading numba's compiled "
          "Cholesky, or compiling it where no cache is on disk)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(pathlib.Path(__file__).resolve().parents[2] / "shared" / "data"))
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--plain-only", action="store_true", help="only the comparison with plain_transfer.py")
    ap.add_argument("--repeats", type=int, default=2, help="repeats of the plain comparison (best is kept)")
    args = ap.parse_args()
    d = pathlib.Path(args.data) / "meshes" / "sumner"
    sv, sf = load_mesh(d / "horse_ref.obj")
    poses, _ = load_mesh_sequence(sorted(d.glob("horse-*.obj")))
    tv, tf = load_mesh(d / "camel_ref.obj")
    markers = load_markers(d / "horse_camel.cons")
    print(f"torch threads: {torch.get_num_threads()}; source {sv.shape[0]} V, target {tv.shape[0]} V, "
          f"{markers.shape[0]} markers")
    against_plain(sv, sf, poses, tv, tf, markers, args.repeats)
    if args.plain_only:
        return

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RetargetWarning)
        t0 = time.perf_counter()
        corr = correspond(sv, sf, tv, tf, markers, progress=False)
        t_corr = time.perf_counter() - t0
    print(f"correspondence: {t_corr:.2f} s (target < 30 s) -> {'OK' if t_corr < 30 else 'SLOW'}; {corr.summary()}")

    t0 = time.perf_counter()
    dt = DeformationTransfer(sv, sf, tv, tf, corr, TransferWeights())
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    ours = dt._solver(dt.weights.w5)
    t_factor = time.perf_counter() - t0
    print(f"build operators: {t_build:.2f} s; Schur + factor: {t_factor:.2f} s; {dt.stats}")

    # the same frame system both ways
    grads = dt.source_gradients(poses.double())
    prev = tv.double().numpy()
    inputs, wt = dt.frame_inputs(grads[3], prev)
    A, op, const = dt.system(wt)
    t0 = time.perf_counter()
    ref_lu = spla.splu(A.tocsc())
    t_ref_factor = time.perf_counter() - t0
    print(f"plain splu of the full system ({A.shape[0]} unknowns): factor {t_ref_factor:.2f} s")

    def ref_solve():
        return ref_lu.solve(op @ inputs + const)

    def our_solve():
        return ours.factor.solve(ours.rhs_op @ inputs + ours.rhs_const)

    t_ref, y_ref = best(ref_solve, 5)
    t_our, y_our = best(our_solve, 5)
    nk = y_our.shape[0]
    keep_v = int(dt._keep[:dt._nvw].sum())
    free_v = int(dt._free[:dt._nvw].sum())
    err = np.abs(y_our[:keep_v] - y_ref[:free_v]).max() if keep_v == free_v else float("nan")
    print(f"per-frame back-substitution: plain splu {t_ref * 1e3:.1f} ms, ours {t_our * 1e3:.1f} ms "
          f"({nk} unknowns) -> ratio {t_ref / t_our:.2f}x (target >= 1); max difference {err:.2e}")

    # whole frames, including source gradients, right-hand side and translation
    def one_frame():
        return dt.solve_frame(poses[3], previous=prev)
    t_frame, _ = best(one_frame, 3)
    print(f"one whole frame (gradients, rhs, solve, translation): {t_frame * 1e3:.1f} ms")

    clip = poses[torch.arange(args.frames) % poses.shape[0]]
    t0 = time.perf_counter()
    out = dt.transfer(clip, progress=False)  # includes factoring frame 0's system (no E5 there)
    t_clip = time.perf_counter() - t0
    print(f"{args.frames} frames: {t_clip:.2f} s ({t_clip / args.frames * 1e3:.1f} ms/frame; target < 5 s) -> "
          f"{'OK' if t_clip < 5 else 'SLOW'}; finite: {bool(torch.isfinite(out).all())}")

    # the same loop with the plain splu of the full systems swapped in (factored beforehand, not timed)
    from torchretarget.transfer.deformation_transfer import _Solver

    class PlainLU:
        def __init__(self, matrix):
            self.lu = spla.splu(matrix.tocsc())

        def solve(self, rhs):
            return self.lu.solve(rhs)

    saved = dict(dt._solvers)
    for key in list(saved):
        A_k, op_k, const_k = dt.system(key)
        dt._solvers[key] = _Solver(PlainLU(A_k), op_k, const_k)
    t0 = time.perf_counter()
    out_ref = dt.transfer(clip, progress=False)
    t_clip_ref = time.perf_counter() - t0
    dt._solvers = saved
    print(f"{args.frames} frames with plain splu back-substitution: {t_clip_ref:.2f} s -> ours is "
          f"{t_clip_ref / t_clip:.2f}x faster end to end; max difference {float((out - out_ref).abs().max()):.2e}")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"(load average during the run: {load:.1f} on {os.cpu_count()} CPUs; timings scale with it)")


if __name__ == "__main__":
    main()
