"""Benchmark: texture-mapped rendering of 100 frames of 512 x 512 (target: under 5 s on 2 cores).

An AnimatedDrawings character (~1.8k-vertex mesh) deformed by ARAP with moving handles, rendered
with the default anti-aliasing (2 x 2 supersampling at the outline) and without it, by the compiled
kernels (``backend="numba"``, the default on CPU) against the torch path (``backend="torch"``, the
reference) in alternating rounds of the same process; the frames of the two must be equal. The
machine may be shared: numbers are noisy, the ratios less so.

    python scripts/bench_render.py [--frames 100] [--size 512] [--rounds 2] [--threads N]
"""
from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time

import torch

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from bench_arap import DATA, character, handle_paths  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--char", default="char3")
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--rounds", type=int, default=2, help="alternating rounds of each backend")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    args = ap.parse_args()
    import imageio.v3 as iio
    from torchretarget.render.texture import render_textured
    from torchretarget.warp.arap import ARAPDeformer
    if args.threads:
        torch.set_num_threads(args.threads)
    mesh, pts, _ = character(args.char)
    tex = torch.from_numpy(iio.imread(DATA / args.char / "texture.png")).permute(2, 0, 1).float() / 255
    H, W = tex.shape[1:]
    # fit the character into the canvas
    s = 0.9 * args.size / max(H, W)
    verts = ARAPDeformer(mesh.vertices, mesh.faces, torch.arange(pts.shape[0])).solve(handle_paths(pts, args.frames))
    verts = verts * s + 0.05 * args.size
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, load average {os.getloadavg()[0]:.1f}; "
          f"{args.char}: {mesh.vertices.shape[0]} vertices, {mesh.faces.shape[0]} triangles, texture {W}x{H} -> "
          f"canvas {args.size}x{args.size}")
    for ss in (2, 1):
        kw = dict(size=(args.size, args.size), supersample=ss)
        times = {"torch": [], "numba": []}
        out = {}
        for b in times:  # warm-up (the kernels load from numba's cache, or compile once)
            render_textured(tex, mesh.vertices, mesh.faces, verts[:2], backend=b, **kw)
        for _ in range(args.rounds):
            for b in times:
                t0 = time.perf_counter()
                out[b] = render_textured(tex, mesh.vertices, mesh.faces, verts, backend=b, **kw)
                times[b].append(time.perf_counter() - t0)
        same = torch.equal(out["torch"], out["numba"])
        tt, tn = min(times["torch"]), min(times["numba"])
        print(f"supersample {ss}: {args.frames} frames, best of {args.rounds}: compiled {tn:.2f} s "
              f"({tn / args.frames * 1e3:.1f} ms/frame), torch path {tt:.2f} s ({tt / args.frames * 1e3:.1f} "
              f"ms/frame): {tt / tn:.1f}x (rounds {', '.join(f'{a / b:.1f}x' for a, b in zip(times['torch'], times['numba']))}); "
              f"frames equal: {same}; target 100 frames < 5 s: {'met' if tn * 100 / args.frames < 5 else 'not met'} "
              f"(load average {os.getloadavg()[0]:.1f})")
        assert same and out["numba"].shape == (args.frames, 3, args.size, args.size)
    return 0


if __name__ == "__main__":
    sys.exit(main())
