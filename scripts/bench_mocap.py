"""Benchmark: the CMU 131_01 clip (994 frames at 120 fps) solved and rendered onto AnimatedDrawings' char1.

Runs the stages of ``task: motion_to_drawing`` (configs/motion_to_drawing_cmu_walk_char1.yaml) on every
frame of the clip (``motion.fps: null``), without writing files, and prints frames per second for the ARAP
solve alone, for the rendering, and for both. It counts the sparse factorisations (scipy ``splu`` and the supernodal
Cholesky of warp/arap.py) while the deformer is built and while the frames are solved, with their sizes: the solve must
stay a back-substitution on the factors built once (the flip guard's small patch systems excepted, which
are counted apart). The reference, in the same process: a per-frame ``spsolve`` of the same two-step
system on ``--spsolve-frames`` frames (a new factorisation every frame, as AnimatedDrawings' ARAP does),
against our two-step solve of the whole clip. The render (the compiled kernels, the default) is timed
against the torch path (``backend="torch"``) on ``--render-ref-frames`` frames of the same run.
The flip guard: its time (the same solve without it, timed
too) per guarded frame, the frames it leaves inverted and its energy over the unguarded refinement's; with
``--reference-guard`` an earlier ``flip_guard.py`` is timed on the same frames, alternating with ours.

    python scripts/bench_mocap.py                  # the whole clip
    python scripts/bench_mocap.py --frames 200     # its first 200 frames
    git show ff70bc0:torchretarget/warp/flip_guard.py > /tmp/guard_ff70bc0.py
    python scripts/bench_mocap.py --reference-guard /tmp/guard_ff70bc0.py   # against the guard before issue 12's speed-up
"""
from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time

import numpy as np
import torch

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))


class FactorCounter:
    """Counts ``scipy.sparse.linalg.splu`` calls and sparse Cholesky builds per phase, with matrix sizes."""

    def __init__(self):
        import scipy.sparse.linalg as spla
        from torchretarget.transfer import _sparse
        from torchretarget.warp import arap, flip_guard

        self.phase, self.calls, self.in_guard = "other", {}, False
        self._spla, self._arap, self._fg = spla, arap, flip_guard
        self._splu, self._band = spla.splu, arap._SparseCholesky.__init__
        self._patch_band, self._guard = flip_guard._Patches.banded_factor, flip_guard.FlipGuard.guard
        self._sparse, self._spd = _sparse, _sparse.SPDFactor.__init__
        self._init, self._solve = arap.ARAPDeformer.__init__, arap.ARAPDeformer.solve_report
        counter = self

        def splu(A, *a, **k):
            counter.calls.setdefault(counter.phase, []).append(("splu", A.shape[0], counter.in_guard))
            return counter._splu(A, *a, **k)

        def band(obj, A, *a, **k):
            counter.calls.setdefault(counter.phase, []).append(("sparse Cholesky", A.shape[0], counter.in_guard))
            return counter._band(obj, A, *a, **k)

        def patch_band(obj, *a, **k):  # the guard's descent: a banded Cholesky of its patches (LAPACK)
            counter.calls.setdefault(counter.phase, []).append(("banded Cholesky", obj.n, True))
            return counter._patch_band(obj, *a, **k)

        def spd(obj, A, *a, **k):  # the guard's Newton descent (the whole mesh's go through _SparseCholesky)
            if counter.in_guard:
                counter.calls.setdefault(counter.phase, []).append(("supernodal Cholesky", A.shape[0], True))
            return counter._spd(obj, A, *a, **k)

        def guard(obj, *a, **k):
            counter.in_guard = True
            try:
                return counter._guard(obj, *a, **k)
            finally:
                counter.in_guard = False

        def in_phase(phase, fn):  # counts what fn factorises under phase
            def wrapped(obj, *a, **k):
                counter.phase = phase
                try:
                    return fn(obj, *a, **k)
                finally:
                    counter.phase = "other"
            return wrapped

        init, solve = in_phase("setup", self._init), in_phase("solve", self._solve)

        spla.splu, arap._SparseCholesky.__init__ = splu, band
        flip_guard._Patches.banded_factor, flip_guard.FlipGuard.guard = patch_band, guard
        _sparse.SPDFactor.__init__ = spd
        arap.ARAPDeformer.__init__, arap.ARAPDeformer.solve_report = init, solve

    def restore(self):
        self._spla.splu, self._arap._SparseCholesky.__init__ = self._splu, self._band
        self._fg._Patches.banded_factor, self._fg.FlipGuard.guard = self._patch_band, self._guard
        self._sparse.SPDFactor.__init__ = self._spd
        self._arap.ARAPDeformer.__init__, self._arap.ARAPDeformer.solve_report = self._init, self._solve

    def summary(self, phase: str) -> str:
        calls = self.calls.get(phase, [])
        whole = [c[:2] for c in calls if not c[2]]
        patch = [c[:2] for c in calls if c[2]]
        text = f"{len(whole)} of the whole mesh's systems"
        if whole:
            text += " (" + ", ".join(f"{k} {n}x{n}" for k, n in whole) + ")"
        if patch:
            kinds = {}
            for k, _ in patch:
                kinds[k] = kinds.get(k, 0) + 1
            text += (f"; {len(patch)} flip-guard patch systems (" + ", ".join(f"{n} {k}" for k, n in kinds.items())
                     + f"; the rounds splu, the descent banded, the Newton steps supernodal; largest "
                     f"{max(n for _, n in patch)} unknowns: all guarded frames' patches together)")
        return text


def guard_report(arap, rest: torch.Tensor, faces: torch.Tensor, q: torch.Tensor, sol, reference) -> None:
    """The flip guard on the frames it guarded: its time per guarded frame (timed alone, on the unguarded
    refinement's meshes) against the refinement's (the same solve without the guard), the frames it leaves
    inverted and its energy over the unguarded refinement's (folded); with ``reference`` an earlier guard's on
    the same frames (best of two rounds, alternating)."""
    import importlib.util

    G = len(sol.guarded_frames)
    if not G:
        print("flip guard: no frame to guard")
        return
    t0 = time.perf_counter()
    plain = arap.solve_report(q, flip_rounds=0)
    t_plain = time.perf_counter() - t0
    X = plain.vertices.numpy()[sol.guarded_frames]
    g = arap._guard
    guards = {"ours": g}
    if reference:
        spec = importlib.util.spec_from_file_location("reference_guard", reference)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        guards["reference"] = mod.FlipGuard(g.faces, g.rest_sign, g.we, g.ex, g.ey, g.handle_vertex, g.rest_area2)
    times, out = {k: [] for k in guards}, {}
    for _ in range(2 if reference else 1):
        for name in sorted(guards, reverse=True):  # the reference first
            t0 = time.perf_counter()
            out[name] = guards[name].guard(X.copy(), max(arap.iterations, 1), arap.flip_rounds)
            times[name].append(time.perf_counter() - t0)
    t_ours = min(times["ours"])
    print(f"flip guard on its {G} frames: {t_ours:.2f} s = {t_ours / G * 1e3:.1f} ms per guarded frame; the solve "
          f"without it {t_plain:.2f} s (the guard {100 * t_ours / (t_ours + t_plain):.0f} % of both)")
    for name in sorted(guards, reverse=True):
        inv = g.inverted(out[name])
        print(f"  guard {name}: {min(times[name]) / G * 1e3:.1f} ms per guarded frame, {int(inv.any(1).sum())} frames "
              f"left inverted (most {int(inv.sum(1).max())}), energy {float(g.energy(out[name]).sum() / g.energy(X).sum()):.4f}x "
              f"the unguarded")
    if reference:
        print(f"  guard speed-up over the reference: {min(times['reference']) / t_ours:.2f}x")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "motion_to_drawing_cmu_walk_char1.yaml"))
    ap.add_argument("--frames", type=int, default=None, help="BVH frames used (default: the whole clip)")
    ap.add_argument("--spsolve-frames", type=int, default=20, help="frames timed for the per-frame reference")
    ap.add_argument("--render-frames", type=int, default=None, help="frames rendered (default: all)")
    ap.add_argument("--render-ref-frames", type=int, default=32,
                    help="frames rendered by the torch path, the render's reference (default 32)")
    ap.add_argument("--reference-guard", default=None,
                    help="an earlier flip_guard.py (e.g. `git show REV:torchretarget/warp/flip_guard.py > old.py`): "
                         "its guard is timed on the same frames, alternating with ours")
    args = ap.parse_args()

    import logging

    from bench_arap import spsolve_per_frame
    from torchretarget.config import load_config
    from torchretarget.mesh2d.motion import skeleton_layers
    from torchretarget.mesh2d.triangulate import triangulate_silhouette
    from torchretarget.pipelines.cartoon_retarget import triangle_weights
    from torchretarget.pipelines.motion_to_drawing import drive
    from torchretarget.render.texture import render_textured
    from torchretarget.warp.arap import ARAPDeformer

    overrides = ["motion.fps=null", "run.progress=false"] + ([f"motion.stop={args.frames}"] if args.frames else [])
    cfg = load_config(args.config, overrides)
    ch = cfg.character
    t0 = time.perf_counter()
    d = drive(cfg, logging.getLogger("bench_mocap"))
    t_drive = time.perf_counter() - t0
    # the pipeline's mesh, weights and deformer (pipelines.cartoon_retarget.deform_and_render), without files
    uniq, group = torch.unique(d.rest, dim=0, return_inverse=True)
    mesh = triangulate_silhouette(d.tg.mask, tolerance=ch.mesh.tolerance, max_edge=ch.mesh.max_edge,
                                  min_angle=ch.mesh.min_angle, holes=ch.mesh.holes, points=uniq)
    rest, faces = mesh.vertices, mesh.faces
    weights = triangle_weights(ch, rest, faces, d.names, d.rest)
    paths = d.proj.handles
    F, V = paths.shape[0], rest.shape[0]
    q = torch.zeros(F, len(uniq), 2, dtype=torch.float64).index_add_(1, group, paths)
    q /= torch.bincount(group, minlength=len(uniq)).to(torch.float64)[None, :, None]
    counter = FactorCounter()
    try:
        t0 = time.perf_counter()
        arap = ARAPDeformer(rest, faces, torch.arange(len(uniq)), weights=weights, iterations=ch.arap.iterations,
                            flip_rounds=ch.arap.flip_rounds, acceleration=ch.arap.acceleration, energy=ch.arap.energy)
        t_setup = time.perf_counter() - t0
        t0 = time.perf_counter()
        sol = arap.solve_report(q)
        t_solve = time.perf_counter() - t0
        first = dict(counter.calls)
        counter.calls = {}
        t0 = time.perf_counter()
        arap.solve_report(q[: min(F, 50)])  # a second clip on the same deformer: no whole-mesh factorisation
        t_again = time.perf_counter() - t0
        again = dict(counter.calls)
    finally:
        counter.restore()
    priority = skeleton_layers(rest, faces, d.rest, d.par)
    R = min(F, args.render_frames or F)

    def render(backend: str, n: int) -> float:
        """Seconds per frame rendering the first n frames as the pipeline does (chunks of 16)."""
        t0 = time.perf_counter()
        for s in range(0, n, 16):
            render_textured(d.tg.image, rest, faces, sol.vertices[s:min(s + 16, n)], background=None,
                            supersample=ch.render.supersample, priority=priority, backend=backend)
        return (time.perf_counter() - t0) / n

    render("numba", 2)  # the compiled kernels load (or compile) once
    n_ref = min(R, args.render_ref_frames)
    per_ref = render("torch", n_ref)  # the reference: the torch path, on the first frames
    per_frame = render("numba", R)
    t_render = per_frame * F  # for all F frames

    print(f"load average {os.getloadavg()[0]:.1f} (1 min), torch threads {torch.get_num_threads()}")
    print(f"{cfg.motion.bvh.name} onto {ch.folder.name}: {F} frames at {d.fps:g} fps (every frame), {V} vertices, "
          f"{faces.shape[0]} triangles, {len(uniq)} handles; read, mapped and projected in {t_drive:.2f} s")
    print(f"ARAP setup: {t_setup:.2f} s; solve ({ch.arap.iterations} refinement iterations, flip guard "
          f"{ch.arap.flip_rounds} rounds, {len(sol.guarded_frames)} frames guarded, {len(sol.unresolved_frames)} "
          f"left inverted): {t_solve:.2f} s = {F / t_solve:.1f} frames/s")
    print(f"render ({d.tg.image.shape[2]}x{d.tg.image.shape[1]}, supersample {ch.render.supersample}, {R} frames"
          f"{'' if R == F else f' timed, scaled to {F}'}): {t_render:.2f} s = {F / t_render:.1f} frames/s "
          f"({per_frame * 1e3:.0f} ms/frame; the torch path, {n_ref} frames just before: {per_ref * 1e3:.0f} ms/frame, "
          f"{per_ref / per_frame:.1f}x); solve + render {F / (t_solve + t_render):.1f} frames/s")
    counter.calls = {"setup": first.get("setup", []), "solve": first.get("solve", []), "again": again.get("solve", [])}
    print(f"factorisations building the deformer: {counter.summary('setup')}")
    print(f"factorisations solving the {F} frames: {counter.summary('solve')}")
    print(f"factorisations solving 50 frames again on the same deformer ({t_again:.2f} s): "
          f"{counter.summary('again')}")
    guard_report(arap, rest, faces, q, sol, args.reference_guard)

    # the reference: a new factorisation per frame (same two-step system, uniform weights), against ours
    two = ARAPDeformer(rest, faces, torch.arange(len(uniq)), iterations=0, flip_rounds=0)
    n = min(args.spsolve_frames, F)
    t0 = time.perf_counter()
    ref = spsolve_per_frame(two, rest, faces, q[:n])
    per_ref = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    ours = two.solve(q)
    per_ours = (time.perf_counter() - t0) / F
    err = float(np.abs(ours[:n].numpy() - ref).max())
    print(f"two-step closed form: per-frame spsolve (reference, {n} frames) {per_ref * 1e3:.1f} ms/frame; ours, "
          f"the whole clip on one factorisation, {per_ours * 1e3:.2f} ms/frame: {per_ref / per_ours:.0f}x "
          f"(max difference {err:.1e} px)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
