"""Benchmark: ARAPDeformer's per-frame solve vs libigl's arap_solve and a per-frame scipy spsolve.

Same mesh (an AnimatedDrawings character's silhouette, ~1,800 vertices, its joints as handles) and the
same handle paths for all three. Ours is timed twice: the two-step closed form (``iterations=0``) and
the default refinement (``DEFAULT_ITERATIONS`` local/global iterations, Anderson-accelerated; the flip
guard off, as its work depends on the motion), with torch's threads and with one thread (the
refinement splits the frames over ``torch.get_num_threads()``, one range per thread), in ``--rounds``
rounds alternating with libigl's: per round the ratio libigl / ours, then their median, best and worst
(the machine may be shared: the load average before and after is printed), and the same rounds in CPU
time (ours: the critical path over the threads, :class:`CriticalPath`: the waits for a core left out, so
it holds only where both cores are free). Also times 1,000 frames of
a ~2,000-vertex mesh solved at once (best and median of 3), both ways, with the defaults (flip guard on:
this motion, each handle circling its rest place by 4-14 px, inverts no triangle, so the guard only
counts them).

    python scripts/bench_arap.py [--frames 1000] [--char char1] [--rounds 5]

libigl (``pip install libigl``) is benchmark-only; without it that comparison is skipped (exit 0).
"""
from __future__ import annotations

import argparse
import math
import os
import pathlib
import statistics
import sys
import threading
import time

import numpy as np
import torch

ROOT = pathlib.Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "characters" / "animated-drawings"


def character(name: str, max_edge=None):
    import imageio.v3 as iio
    from torchretarget.io.characters import read_animated_drawing
    from torchretarget.mesh2d.triangulate import triangulate_silhouette
    folder = DATA / name
    if not folder.is_dir():
        print(f"real data folder {folder} is absent; nothing to benchmark")
        sys.exit(0)
    mask = iio.imread(folder / "mask.png") > 127
    joints = {}
    for name, loc in read_animated_drawing(folder).joints.items():  # one name per location (root = hip)
        if loc not in joints.values():
            joints[name] = loc
    pts = torch.tensor(list(joints.values()), dtype=torch.float64)
    mesh = triangulate_silhouette(mask, points=pts, max_edge=max_edge)
    return mesh, pts, list(joints)


def handle_paths(pts: torch.Tensor, frames: int) -> torch.Tensor:
    """Each handle circles around its rest place with its own phase (a few pixels to ~15 px)."""
    t = torch.arange(frames, dtype=torch.float64)[:, None] / 24.0
    k = torch.arange(pts.shape[0], dtype=torch.float64)[None]
    amp = 4.0 + 10.0 * (k % 3) / 2
    dx = amp * torch.sin(2 * math.pi * t + k)
    dy = amp * torch.cos(2 * math.pi * t + 0.5 * k)
    return pts[None] + torch.stack([dx, dy], -1)


class CriticalPath:
    """CPU time of a solve's critical path: the calling thread's CPU time outside the refinement's thread
    ranges, plus the slowest range's (``_arap_kernels.run_parts`` timed per range with ``thread_time``). On a
    loaded machine the wall clock counts the waits for a core; this does not (cache contention it does)."""

    def __enter__(self):
        from torchretarget.warp import _arap_kernels
        self._kernels, self._run_parts, self._ranges = _arap_kernels, _arap_kernels.run_parts, []
        main, ranges, run_parts = threading.get_ident(), self._ranges, self._run_parts

        def timed(fn, n_columns):
            def part(b0, b1):
                c0 = time.thread_time()
                fn(b0, b1)
                ranges.append((threading.get_ident() == main, time.thread_time() - c0))
            run_parts(part, n_columns)
        _arap_kernels.run_parts = timed
        self._c0 = time.thread_time()
        return self

    def __exit__(self, *exc):
        self._kernels.run_parts = self._run_parts
        own = sum(t for on_main, t in self._ranges if on_main)
        self.seconds = time.thread_time() - self._c0 - own + max((t for _, t in self._ranges), default=0.0)
        return False


def spsolve_per_frame(arap, rest, faces, q: torch.Tensor) -> np.ndarray:
    """The same two-step system, assembled once, but solved from scratch every frame (no factor reuse)."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla
    from torchretarget.warp.arap import edge_operator, fitted_edges, step_one_operator
    V, K = rest.shape[0], q.shape[1]
    R1 = step_one_operator(rest, faces)
    G = R1.T @ R1
    C = sp.csr_matrix((np.ones(K), (np.arange(K), np.arange(K))), shape=(K, V))  # handles are vertices 0..K-1
    C2 = sp.block_diag([C, C])
    KKT1 = sp.bmat([[G, C2.T], [C2, None]]).tocsc()
    D = edge_operator(faces, None, V)
    KKT2 = sp.bmat([[D.T @ D, C.T], [C, None]]).tocsc()
    out = np.zeros((q.shape[0], V, 2))
    for f in range(q.shape[0]):
        qf = q[f].numpy()
        z1 = spla.spsolve(KKT1, np.concatenate([np.zeros(2 * V), qf[:, 0], qf[:, 1]]))
        inter = torch.from_numpy(np.stack([z1[:V], z1[V:2 * V]], 1))[None]
        fe = fitted_edges(inter, rest, faces)[0].reshape(-1, 2).numpy()  # (3T, 2)
        b = D.T @ fe
        for d in range(2):
            out[f, :, d] = spla.spsolve(KKT2, np.concatenate([b[:, d], qf[:, d]]))[:V]
    return out


def guarded_timing(name: str) -> str:
    """The defaults with the flip guard on, on a motion that folds: the harness's large joint swings (48
    frames, seed 0) on the character's own skeleton; the guard's share of the time, same run."""
    import imageio.v3 as iio
    from torchretarget.io.characters import read_animated_drawing
    from torchretarget.mesh2d.triangulate import triangulate_silhouette
    from torchretarget.synthetic.joint_motion import swing_skeleton
    from torchretarget.warp.arap import ARAPDeformer
    ch = read_animated_drawing(DATA / name)
    mask = iio.imread(DATA / name / "mask.png") > 127
    kp = torch.tensor(list(ch.joints.values()), dtype=torch.float64)
    uniq, group = torch.unique(kp, dim=0, return_inverse=True)  # coincident joints share a vertex
    mesh = triangulate_silhouette(mask, points=uniq)
    paths = swing_skeleton(ch.joints, ch.parents, n_frames=48, motion="large", seed=0)
    q = torch.zeros(48, len(uniq), 2, dtype=torch.float64).index_add_(1, group, paths)
    q /= torch.bincount(group).to(torch.float64)[None, :, None]
    arap = ARAPDeformer(mesh.vertices, mesh.faces, torch.arange(len(uniq)))
    arap.solve_report(q[:2])  # factors the refinement's system
    times = {0: [], None: []}
    for _ in range(2):  # alternate rounds
        for rounds in (0, None):
            t0 = time.perf_counter()
            sol = arap.solve_report(q, flip_rounds=rounds)
            times[rounds].append(time.perf_counter() - t0)
    off, on = min(times[0]) / 48, min(times[None]) / 48
    return (f"ours, defaults with the flip guard, {name} on the harness's large motion (48 frames, guard on "
            f"{len(sol.guarded_frames)} frames, {len(sol.unresolved_frames)} left inverted): {on * 1e3:.2f} ms/frame, "
            f"guard off {off * 1e3:.2f} ms/frame; the guard's share {(on - off) / on * 100:.0f} %, "
            f"{(on - off) * 48 / max(len(sol.guarded_frames), 1) * 1e3:.1f} ms per guarded frame")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--char", default="char1")
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--spsolve-frames", type=int, default=20, help="frames timed for the spsolve reference")
    ap.add_argument("--igl-frames", type=int, default=20, help="frames timed for libigl")
    ap.add_argument("--refined-frames", type=int, default=48, help="frames timed for the refinement (one clip)")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    ap.add_argument("--rounds", type=int, default=5, help="alternate rounds of ours and libigl")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    import scipy.sparse as sp
    from torchretarget.warp.arap import DEFAULT_ITERATIONS, ARAPDeformer
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads; load average {os.getloadavg()[0]:.1f}")
    mesh, pts, names = character(args.char)
    rest, faces = mesh.vertices, mesh.faces
    K = pts.shape[0]
    print(f"mesh: {args.char}, {rest.shape[0]} vertices, {faces.shape[0]} triangles, {K} handles")
    q = handle_paths(pts, args.frames)

    t0 = time.perf_counter()
    arap = ARAPDeformer(rest, faces, torch.arange(K), iterations=0, flip_rounds=0)
    t_setup = time.perf_counter() - t0
    arap.solve(q[:8])  # warm-up
    t0 = time.perf_counter()
    ours = arap.solve(q)
    t_all = time.perf_counter() - t0
    per_ours = t_all / args.frames
    print(f"ours, two-step: setup {t_setup * 1e3:.1f} ms; {args.frames} frames at once {t_all * 1e3:.1f} ms "
          f"= {per_ours * 1e6:.1f} us/frame")
    t0 = time.perf_counter()
    for f in range(min(args.frames, 50)):
        arap.solve(q[f])
    per_single = (time.perf_counter() - t0) / min(args.frames, 50)
    print(f"ours, two-step, one frame per call: {per_single * 1e3:.2f} ms/frame")
    nref = min(args.frames, args.refined_frames)
    t0 = time.perf_counter()
    arap.solve(q[:2], iterations=DEFAULT_ITERATIONS)  # factors the refinement's system (first use)
    print(f"ours, refinement setup (area-weighted system, first use): {(time.perf_counter() - t0) * 1e3:.1f} ms")
    arap.solve(q[:nref], iterations=1)  # warm-up (numba's kernels load from their cache)
    t0 = time.perf_counter()
    arap.solve(q[:nref], iterations=DEFAULT_ITERATIONS)
    per_ref = (time.perf_counter() - t0) / nref
    print(f"ours, refined ({DEFAULT_ITERATIONS} iterations): {nref} frames at once "
          f"{per_ref * nref * 1e3:.1f} ms = {per_ref * 1e3:.2f} ms/frame")

    guard_row = guarded_timing(args.char)
    if guard_row:
        print(guard_row)

    n = min(args.spsolve_frames, args.frames)
    t0 = time.perf_counter()
    ref = spsolve_per_frame(arap, rest, faces, q[:n])
    per_sp = (time.perf_counter() - t0) / n
    err = float(np.abs(ref - ours[:n].numpy()).max())
    print(f"scipy spsolve per frame (same system, no factor reuse): {per_sp * 1e3:.2f} ms/frame "
          f"(max difference to ours {err:.2e} px)")
    print(f"  ratio spsolve / ours (clip at once): {per_sp / per_ours:.0f}x; "
          f"spsolve / ours (one frame per call): {per_sp / per_single:.1f}x")

    try:
        import igl
    except ImportError:
        print("libigl is not installed (pip install libigl): libigl comparison skipped")
        igl = None
    if igl is not None:
        V2, F2 = rest.numpy().astype(np.float64), faces.numpy().astype(np.int64)
        b = np.arange(K, dtype=np.int32)
        n = min(args.igl_frames, args.frames)
        try:  # the binding's API changes between releases: only its calls are guarded, not our code
            t0 = time.perf_counter()
            data = igl.ARAPData()
            data.max_iter = 10
            igl.arap_precomputation(V2, F2, 2, b, data)
            precomp = time.perf_counter() - t0
            igl.arap_solve(q[0].numpy(), data, V2.copy())  # the solve's signature too, before the timed rounds
        except Exception as exc:
            print(f"libigl present but its ARAP API could not be driven ({type(exc).__name__}: {exc}); skipped")
            data = None
        if data is not None:
            threads = torch.get_num_threads()
            counts = sorted({threads, 1}, reverse=True)
            ours = {nt: [] for nt in counts}
            theirs, ours_cpu, theirs_cpu = [], [], []
            load0 = os.getloadavg()[0]
            for _ in range(args.rounds):  # alternate rounds (ours with each thread count, then libigl): the same load
                for nt in counts:
                    torch.set_num_threads(nt)
                    with CriticalPath() as cp:
                        t0 = time.perf_counter()
                        arap.solve(q[:nref], iterations=DEFAULT_ITERATIONS)
                        ours[nt].append((time.perf_counter() - t0) / nref)
                    if nt == threads:
                        ours_cpu.append(cp.seconds / nref)
                torch.set_num_threads(threads)
                U = V2.copy()
                t0, c0 = time.perf_counter(), time.process_time()
                for f in range(n):
                    U = igl.arap_solve(q[f].numpy(), data, U)
                theirs.append((time.perf_counter() - t0) / n)
                theirs_cpu.append((time.process_time() - c0) / n)
            per_igl = min(theirs)
            print(f"libigl arap_solve, 10 iterations: precomputation {precomp * 1e3:.1f} ms, "
                  f"{statistics.median(theirs) * 1e3:.2f} ms/frame median, {per_igl * 1e3:.2f} best of {args.rounds} rounds")
            print(f"  ratio libigl / ours two-step (clip at once): {per_igl / per_ours:.0f}x; "
                  f"libigl / ours two-step (one frame per call): {per_igl / per_single:.1f}x")
            for nt in counts:
                ratios = [t / o for o, t in zip(ours[nt], theirs)]  # per round: libigl's time over ours, same moment
                print(f"  libigl / ours refined ({DEFAULT_ITERATIONS} iterations, {nref} frames at once, {nt} "
                      f"thread{'s' if nt > 1 else ''}), {args.rounds} alternate rounds at load {load0:.1f}-"
                      f"{os.getloadavg()[0]:.1f}: median {statistics.median(ratios):.1f}x, best {max(ratios):.1f}x, "
                      f"worst {min(ratios):.1f}x (target >= 10x); ours {statistics.median(ours[nt]) * 1e3:.2f} ms/frame "
                      f"median, {min(ours[nt]) * 1e3:.2f} best")
            cpu_ratios = [t / o for o, t in zip(ours_cpu, theirs_cpu)]
            print(f"  CPU time, the same rounds ({threads} threads; ours: the serial part plus the slowest thread's "
                  f"range, the wall clock if both cores were free; libigl: its process time): ours "
                  f"{statistics.median(ours_cpu) * 1e3:.2f} ms/frame median, libigl {statistics.median(theirs_cpu) * 1e3:.2f}; "
                  f"libigl / ours median {statistics.median(cpu_ratios):.1f}x, worst {min(cpu_ratios):.1f}x")
            print("  per round (ms/frame, ours " + " / ".join(f"{nt}t" for nt in counts) + " vs libigl): "
                  + "; ".join(" / ".join(f"{ours[nt][r] * 1e3:.2f}" for nt in counts) + f" vs {theirs[r] * 1e3:.2f}"
                              for r in range(args.rounds)))

    # one solve for all frames: the refinement's supernodal Cholesky factor vs SuperLU's and the dense inverse
    import scipy.sparse.linalg as spla
    system = arap._refine_system[1]  # the handles eliminated: the free vertices' block of the area Laplacian
    chol, free = system._factor, system._free
    Hc = (arap._D0.T @ sp.diags(arap._we) @ arap._D0).tocsr()[free][:, free].tocsc()
    rhs = np.random.default_rng(0).standard_normal((len(free), 2 * nref))
    lu = spla.splu(Hc)
    Hinv = torch.linalg.inv(torch.from_numpy(Hc.toarray()))
    times = {}
    for name, fn in (("supernodal Cholesky", lambda: chol.solve(rhs)), ("splu", lambda: lu.solve(rhs)),
                     ("dense inverse", lambda: (Hinv @ torch.from_numpy(rhs)).numpy())):
        fn()
        t0 = time.perf_counter()
        fn()
        times[name] = time.perf_counter() - t0
    print(f"one solve of the refinement's system for {nref} frames ({2 * nref} columns): "
          + ", ".join(f"{k} {v * 1e3:.2f} ms" for k, v in times.items()))

    # 1,000 frames of a ~2,000-vertex mesh
    mesh2, pts2, _ = character(args.char, max_edge=None)
    for max_edge in (10.6, 10.4, 10.2, 10.0, 9.8, 9.6, 9.4, 9.2, 9.0):
        mesh2, pts2, _ = character(args.char, max_edge=max_edge)
        if mesh2.vertices.shape[0] >= 2000:
            break
    q2 = handle_paths(pts2, 1000)
    for dtype in (torch.float64, torch.float32):
        # the defaults (flip guard on); this motion folds no triangle, so the guard only counts
        arap2 = ARAPDeformer(mesh2.vertices, mesh2.faces, torch.arange(pts2.shape[0]), dtype=dtype)
        arap2.solve(q2[:40], iterations=0)
        for it in (0, DEFAULT_ITERATIONS):
            ts, cpu = [], []
            for _ in range(3 if it else 1):
                with CriticalPath() as cp:
                    t0 = time.perf_counter()
                    sol = arap2.solve_report(q2, iterations=it)
                    ts.append(time.perf_counter() - t0)
                cpu.append(cp.seconds)
            print(f"1000 frames of a {mesh2.vertices.shape[0]}-vertex mesh, operators in {dtype}, {it} iterations: "
                  + (f"{min(ts):.3f} s best of 3, median {statistics.median(ts):.3f} s" if it else f"{ts[0]:.3f} s")
                  + f" (critical-path CPU {statistics.median(cpu):.3f} s)"
                  + f" (target < 1 s; frames with inverted triangles before the guard: "
                  f"{int((sol.flipped_before_guard > 0).sum())}; load {os.getloadavg()[0]:.1f})")
    print(f"load average at the end {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
