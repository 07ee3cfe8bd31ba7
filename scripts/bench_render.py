"""Benchmark: texture-mapped rendering of 100 frames of 512 x 512 (target: under 5 s on 2 cores).

An AnimatedDrawings character (~1.8k-vertex mesh) deformed by ARAP with moving handles, rendered
with the default anti-aliasing (2 x 2 supersampling) and without it. The machine may be shared:
numbers are noisy.

    python scripts/bench_render.py [--frames 100] [--size 512]
"""
from __future__ import annotations

import argparse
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
    args = ap.parse_args()
    import imageio.v3 as iio
    from torchretarget.render.texture import render_textured
    from torchretarget.warp.arap import ARAPDeformer
    mesh, pts, _ = character(args.char)
    tex = torch.from_numpy(iio.imread(DATA / args.char / "texture.png")).permute(2, 0, 1).float() / 255
    H, W = tex.shape[1:]
    # fit the character into the canvas
    s = 0.9 * args.size / max(H, W)
    verts = ARAPDeformer(mesh.vertices, mesh.faces, torch.arange(pts.shape[0])).solve(handle_paths(pts, args.frames))
    verts = verts * s + 0.05 * args.size
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads; {args.char}: {mesh.vertices.shape[0]} "
          f"vertices, {mesh.faces.shape[0]} triangles, texture {W}x{H} -> canvas {args.size}x{args.size}")
    default_threads = torch.get_num_threads()
    # on a shared machine torch's intra-op threads can be much slower than one: measure both
    for threads in sorted({default_threads, 1}, reverse=True):
        torch.set_num_threads(threads)
        for ss in (2, 1):
            render_textured(tex, mesh.vertices, mesh.faces, verts[:2], size=(args.size, args.size), supersample=ss)
            t0 = time.perf_counter()
            out = render_textured(tex, mesh.vertices, mesh.faces, verts, size=(args.size, args.size),
                                  supersample=ss)
            t = time.perf_counter() - t0
            print(f"{threads} thread(s), supersample {ss}: {args.frames} frames in {t:.2f} s "
                  f"({t / args.frames * 1e3:.1f} ms/frame; target 100 frames < 5 s: "
                  f"{'met' if t * 100 / args.frames < 5 else 'not met'})")
    torch.set_num_threads(default_threads)
    assert out.shape == (args.frames, 3, args.size, args.size)
    return 0


if __name__ == "__main__":
    sys.exit(main())
