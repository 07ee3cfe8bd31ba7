"""Benchmark: the CMU 131_01 clip (994 frames at 120 fps) solved and rendered onto AnimatedDrawings' char1.

Runs ``task: motion_to_drawing`` (configs/motion_to_drawing_cmu_walk_char1.yaml) on every frame of the
clip (``motion.fps: null``) and prints frames per second for the ARAP solve alone, for the rendering, and
for both, from the run's own timings. It counts the sparse factorisations (scipy ``splu`` and the banded
Cholesky) while the deformer is built and while the frames are solved, with their sizes: the solve must
stay a back-substitution on the factors built once (the flip guard's small patch systems excepted, which
are counted apart). The reference, in the same process: a per-frame ``spsolve`` of the same two-step
system on ``--spsolve-frames`` frames (a new factorisation every frame, as AnimatedDrawings' ARAP does),
against our two-step solve of the whole clip.

    python scripts/bench_mocap.py                  # the whole clip
    python scripts/bench_mocap.py --frames 200     # its first 200 frames
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import tempfile
import time

import numpy as np
import torch

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))


class FactorCounter:
    """Counts ``scipy.sparse.linalg.splu`` calls and banded Cholesky builds per phase, with matrix sizes."""

    def __init__(self):
        import scipy.sparse.linalg as spla
        from torchretarget.warp import arap

        self.phase, self.calls = "other", {}
        self._spla, self._arap = spla, arap
        self._splu, self._band = spla.splu, arap._BandedCholesky.__init__
        self._init, self._solve = arap.ARAPDeformer.__init__, arap.ARAPDeformer.solve_report
        counter = self

        def splu(A, *a, **k):
            counter.calls.setdefault(counter.phase, []).append(("splu", A.shape[0]))
            return counter._splu(A, *a, **k)

        def band(obj, A, *a, **k):
            counter.calls.setdefault(counter.phase, []).append(("banded Cholesky", A.shape[0]))
            return counter._band(obj, A, *a, **k)

        def init(obj, *a, **k):
            counter.phase = "setup"
            try:
                return counter._init(obj, *a, **k)
            finally:
                counter.phase = "other"

        def solve(obj, *a, **k):
            counter.phase = "solve"
            try:
                return counter._solve(obj, *a, **k)
            finally:
                counter.phase = "other"

        spla.splu, arap._BandedCholesky.__init__ = splu, band
        arap.ARAPDeformer.__init__, arap.ARAPDeformer.solve_report = init, solve

    def restore(self):
        self._spla.splu, self._arap._BandedCholesky.__init__ = self._splu, self._band
        self._arap.ARAPDeformer.__init__, self._arap.ARAPDeformer.solve_report = self._init, self._solve

    def summary(self, phase: str, n_vertices: int) -> str:
        calls = self.calls.get(phase, [])
        whole = [c for c in calls if c[1] >= n_vertices]
        patch = [c for c in calls if c[1] < n_vertices]
        text = f"{len(whole)} of the whole mesh's systems"
        if whole:
            text += " (" + ", ".join(f"{k} {n}x{n}" for k, n in whole) + ")"
        if patch:
            text += f"; {len(patch)} flip-guard patch systems (largest {max(n for _, n in patch)} unknowns)"
        return text


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "motion_to_drawing_cmu_walk_char1.yaml"))
    ap.add_argument("--frames", type=int, default=None, help="BVH frames used (default: the whole clip)")
    ap.add_argument("--spsolve-frames", type=int, default=20, help="frames timed for the per-frame reference")
    args = ap.parse_args()

    from torchretarget.config import load_config
    from torchretarget.pipelines import execute

    overrides = ["motion.fps=null", "run.progress=false", "character.render.mp4=false",
                 "character.render.png_frames=false", "character.render.spritesheet=false",
                 "character.render.debug_overlay=false"]
    if args.frames:
        overrides.append(f"motion.stop={args.frames}")
    cfg = load_config(args.config, overrides)
    counter = FactorCounter()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        try:
            out, _ = execute(cfg, pathlib.Path(tmp) / "run")
        finally:
            counter.restore()
        wall = time.perf_counter() - t0
        m = json.loads((out / "metrics.json").read_text())
        npz = np.load(out / "retarget.npz")
        rest, faces = torch.from_numpy(npz["rest_vertices"]), torch.from_numpy(npz["faces"])
        hv, hp = torch.from_numpy(npz["handle_vertices"]), torch.from_numpy(npz["handle_positions"])
        weights = torch.from_numpy(npz["triangle_weights"])
    F, V, tm = m["frames"], m["n_vertices"], m["timings"]
    print(f"load average {os.getloadavg()[0]:.1f}, torch threads {torch.get_num_threads()}")
    print(f"{cfg.motion.bvh.name} onto {cfg.character.folder.name}: {F} frames at {m['fps']:g} fps, "
          f"{V} vertices, {m['n_triangles']} triangles, {m['n_handles']} handles")
    print(f"ARAP setup (factorisations): {tm['factor_s']:.2f} s; solve ({cfg.character.arap.iterations} "
          f"refinement iterations, flip guard {cfg.character.arap.flip_rounds} rounds, "
          f"{len(m['refinement']['flip_guard_frames'])} frames guarded): {tm['solve_s']:.2f} s = "
          f"{F / tm['solve_s']:.1f} frames/s")
    print(f"render: {tm['render_s']:.2f} s = {F / tm['render_s']:.1f} frames/s; solve + render "
          f"{F / (tm['solve_s'] + tm['render_s']):.1f} frames/s; the whole run {wall:.1f} s "
          f"({F / wall:.1f} frames/s)")
    print(f"factorisations while building the deformer: {counter.summary('setup', V)}")
    print(f"factorisations while solving {F} frames: {counter.summary('solve', V)}")
    print(f"flipped triangles: max {m['arap']['flipped_triangles_max']} per frame, "
          f"{sum(1 for x in m['flipped_triangles_per_frame'] if x)} frames with any")

    # the reference: a new factorisation per frame (same two-step system), against ours on the whole clip
    from bench_arap import spsolve_per_frame
    from torchretarget.warp.arap import ARAPDeformer

    uniq = hv.unique()
    q = hp[:, [int(torch.nonzero(hv == u)[0]) for u in uniq]]
    arap = ARAPDeformer(rest, faces, uniq, weights=weights, iterations=0, flip_rounds=0)
    n = min(args.spsolve_frames, F)
    t0 = time.perf_counter()
    ref = spsolve_per_frame(arap, rest, faces, q[:n])
    per_ref = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    ours = arap.solve(q)
    per_ours = (time.perf_counter() - t0) / F
    err = float(np.abs(ours[:n].numpy() - ref).max())
    print(f"two-step closed form, per-frame spsolve (reference, {n} frames): {per_ref * 1e3:.1f} ms/frame; "
          f"ours on the whole clip: {per_ours * 1e3:.2f} ms/frame, {per_ref / per_ours:.0f}x "
          f"(max difference {err:.1e} px)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
