"""Measurement: ARAP retargeting of the six AnimatedDrawings characters on known joint motion.

Each character's silhouette is meshed with its joints as handle vertices and driven through the
harness motions (``torchretarget.synthetic.joint_motion.swing_skeleton``, 48 frames, "crossing" (the
pre-calibration moderate, limbs crossing the body), "large" and, when asked, the calibrated "moderate"). Per character and motion it prints: inverted triangles (max over frames, and frames with any),
the ARAP energy (sum over triangles of rest area x |J - R|_F^2, mean over frames) as a fraction of Wang and
Li's TPS baseline on the same handles, for our two-step closed form (``iterations=0``), our refined
solution (the default, or ``--iterations``) and libigl's ``arap_solve`` (10 iterations, same mesh and
handles, each frame started from the previous frame's result), and the refinement's time per frame
against libigl's measured in the same run (noisy: the machine is shared).

    python scripts/eval_arap.py [--chars char1,char6] [--motions crossing,large,moderate] [--iterations 10]
        [--markdown] [--before] [--per-frame]

``--before`` also solves with the flip guard as it was before its Newton descent (``NEWTON_SCHEDULE``
emptied), in the same run: flips, E/TPS and ms/frame. ``--per-frame`` prints each frame's E/TPS (refined,
before, libigl, and the unguarded refinement) with its inverted triangles: where the guard's energy goes.

libigl (``pip install libigl``, in the ``bench`` extra) is optional: without it its columns are empty.
Real data: ``../shared/data/characters/animated-drawings`` (exits 0 with a note when absent).
"""
from __future__ import annotations

import argparse
import pathlib
import sys
import time

import numpy as np
import torch

ROOT = pathlib.Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "characters" / "animated-drawings"


def character_mesh(folder: pathlib.Path):
    """Mesh, unique handle points, joint -> handle index map, the joints and parents of one character."""
    import imageio.v3 as iio
    from torchretarget.io.characters import read_animated_drawing
    from torchretarget.mesh2d.triangulate import triangulate_silhouette
    ch = read_animated_drawing(folder)
    mask = iio.imread(ch.mask)
    mask = (mask[..., :3].mean(-1) if mask.ndim == 3 else mask) > 127
    kp = torch.tensor(list(ch.joints.values()), dtype=torch.float64)
    uniq, group = torch.unique(kp, dim=0, return_inverse=True)  # coincident joints (root, hip) share a vertex
    mesh = triangulate_silhouette(mask, points=uniq)
    return mesh, uniq, group, ch


def unique_paths(paths: torch.Tensor, group: torch.Tensor, n: int) -> torch.Tensor:
    out = torch.zeros(paths.shape[0], n, 2, dtype=torch.float64).index_add_(1, group, paths)
    return out / torch.bincount(group, minlength=n).to(torch.float64)[None, :, None]


def libigl_solve(rest: torch.Tensor, faces: torch.Tensor, q: torch.Tensor, iterations: int = 10):
    """libigl's arap_solve per frame, warm-started from the previous frame; ``(F, V, 2)`` and s/frame."""
    import igl
    V2, F2 = rest.numpy().astype(np.float64), faces.numpy().astype(np.int64)
    data = igl.ARAPData()
    data.max_iter = iterations
    igl.arap_precomputation(V2, F2, 2, np.arange(q.shape[1], dtype=np.int64), data)
    U = V2.copy()
    out = []
    t0 = time.perf_counter()
    for f in range(q.shape[0]):
        U = igl.arap_solve(q[f].numpy(), data, U)
        out.append(U.copy())
    return torch.from_numpy(np.stack(out)), (time.perf_counter() - t0) / q.shape[0]


def evaluate(folder: pathlib.Path, motion: str, iterations, use_igl: bool, before: bool = False,
             per_frame: bool = False) -> dict:
    import torchretarget.warp.flip_guard as flip_guard
    from torchretarget.synthetic.joint_motion import swing_skeleton
    from torchretarget.warp.arap import DEFAULT_FLIP_ROUNDS, ARAPDeformer
    from torchretarget.warp.baseline import tps_baseline
    from torchretarget.warp.distortion import arap_energy, flipped_triangles
    mesh, uniq, group, ch = character_mesh(folder)
    rest, faces = mesh.vertices, mesh.faces
    paths = swing_skeleton(ch.joints, ch.parents, n_frames=48, motion=motion, seed=0)
    q = unique_paths(paths, group, len(uniq))
    base = arap_energy(tps_baseline(rest, uniq, q), rest, faces).mean()
    row = {"char": folder.name, "motion": motion, "V": rest.shape[0], "T": faces.shape[0], "K": len(uniq)}
    arap = ARAPDeformer(rest, faces, torch.arange(len(uniq)), iterations=0, flip_rounds=0)
    runs = [("two-step", 0, 0, None), ("refined", iterations, DEFAULT_FLIP_ROUNDS, None)]
    if before:  # the guard without its Newton descent, alternating with the refined solve (same run)
        runs.insert(1, ("before", iterations, DEFAULT_FLIP_ROUNDS, ()))
    if per_frame:
        runs.append(("unguarded", iterations, 0, None))
    schedule = flip_guard.NEWTON_SCHEDULE
    for label, it, fl, sched in runs:
        flip_guard.NEWTON_SCHEDULE = schedule if sched is None else sched
        try:
            arap.solve_report(q[:2], iterations=it, flip_rounds=fl)  # warm-up
            t0 = time.perf_counter()
            sol = arap.solve_report(q, iterations=it, flip_rounds=fl)
            dt = (time.perf_counter() - t0) / q.shape[0]
        finally:
            flip_guard.NEWTON_SCHEDULE = schedule
        e = arap_energy(sol.vertices, rest, faces)
        flips = flipped_triangles(sol.vertices, rest, faces)
        row[label] = {"flipped_max": int(flips.max()), "flipped_frames": int((flips > 0).sum()),
                      "energy_vs_tps": float(e.mean() / base), "s_per_frame": dt,
                      "energy_per_iteration": sol.energy.sum(1).tolist(), "guarded": sol.guarded_frames,
                      "unresolved": sol.unresolved_frames, "frames": (e / base).tolist(), "flips": flips.tolist()}
    if use_igl:
        vi, dt = libigl_solve(rest, faces, q)
        flips = flipped_triangles(vi, rest, faces)
        e = arap_energy(vi, rest, faces) / base
        row["libigl"] = {"flipped_max": int(flips.max()), "flipped_frames": int((flips > 0).sum()),
                         "energy_vs_tps": float(e.mean()), "s_per_frame": dt, "frames": e.tolist(),
                         "flips": flips.tolist()}
    return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--chars", default="char1,char2,char3,char4,char5,char6")
    ap.add_argument("--motions", default="crossing,large")
    ap.add_argument("--iterations", type=int, default=None, help="refinement iterations (default: the deformer's)")
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--markdown", action="store_true", help="print the table as Markdown")
    ap.add_argument("--before", action="store_true", help="also the guard without its Newton descent (same run)")
    ap.add_argument("--per-frame", action="store_true", help="print each frame's ARAP energy over the clip's mean TPS energy (E / mean E_TPS, not "
                         "the frame's own TPS energy) and inverted triangles")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    if not DATA.is_dir():
        print(f"real data folder {DATA} is absent; nothing to measure")
        return 0
    from torchretarget.warp.arap import DEFAULT_ITERATIONS
    iterations = DEFAULT_ITERATIONS if args.iterations is None else args.iterations
    try:
        import igl  # noqa: F401
        use_igl = True
    except ImportError:
        print("libigl is not installed (pip install libigl): its columns are empty")
        use_igl = False
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads; refinement: {iterations} iterations")
    sep = "|" if args.markdown else " "
    head = ["character", "motion", "V", "two-step: flips, E/TPS", f"refined ({iterations} it): flips, E/TPS",
            "libigl 10 it: flips, E/TPS", "ours ms/frame", "libigl ms/frame"]
    if args.before:
        head[4:4] = ["before Newton: flips, E/TPS"]
        head.append("before ms/frame")
    print(sep.join(head) if not args.markdown else "| " + " | ".join(head) + " |\n|" + "---|" * len(head))
    for name in args.chars.split(","):
        for motion in args.motions.split(","):
            r = evaluate(DATA / name, motion, iterations, use_igl, args.before, args.per_frame)
            cell = lambda d: f"{d['flipped_max']} ({d['flipped_frames']} fr), {d['energy_vs_tps']:.3f}"
            ig = r.get("libigl")
            cols = [r["char"], motion, str(r["V"]), cell(r["two-step"]), cell(r["refined"]),
                    cell(ig) if ig else "-", f"{r['refined']['s_per_frame'] * 1e3:.2f}",
                    f"{ig['s_per_frame'] * 1e3:.2f}" if ig else "-"]
            if args.before:
                cols[4:4] = [cell(r["before"])]
                cols.append(f"{r['before']['s_per_frame'] * 1e3:.2f}")
            print("| " + " | ".join(cols) + " |" if args.markdown else "  ".join(cols), flush=True)
            e = r["refined"]["energy_per_iteration"]
            print(f"    refinement energy per iteration (sum over frames): {e[0]:.4g} -> {e[-1]:.4g}; "
                  f"flip guard on frames {r['refined']['guarded']}, unresolved {r['refined']['unresolved']}",
                  flush=True)
            if args.per_frame:
                labels = [k for k in ("refined", "before", "libigl", "unguarded") if k in r]
                print("    frame  " + "  ".join(f"{k}: E/mean TPS (flips)" for k in labels))
                for f in range(len(r["refined"]["frames"])):
                    print(f"    {f:5d}  " + "  ".join(f"{r[k]['frames'][f]:.4f} ({r[k]['flips'][f]})" for k in labels))
    return 0


if __name__ == "__main__":
    sys.exit(main())
