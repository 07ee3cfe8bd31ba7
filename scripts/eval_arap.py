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
        [--markdown] [--before] [--per-frame] [--flip-free-search]

``--flip-free-search`` (issue 12): per guarded frame, the lowest flip-free energy over several starts (the
guard's mesh with the Newton barrier continued; a flip-free handle path from the rest mesh; temporal chains
from the previous and from the next frame's flip-free mesh: ``FlipGuard.handle_path``), against the converged
folded minimum (300 iterations, no guard), libigl's energy (and its share on libigl's inverted triangles) and
a lower bound on any mesh's energy (``FlipGuard.relaxation_bound``); minutes per clip.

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


def flip_free_search(folder: pathlib.Path, motion: str, use_igl: bool) -> dict:
    """Per guarded frame of the default solve: E/TPS of each flip-free start, the best, the folded minimum,
    libigl's, libigl's on its inverted triangles and the relaxation's lower bound; prints the table."""
    from torchretarget.synthetic.joint_motion import swing_skeleton
    from torchretarget.warp.arap import ARAPDeformer
    from torchretarget.warp.baseline import tps_baseline
    from torchretarget.warp.distortion import arap_energy, flipped_triangles
    from torchretarget.warp.flip_guard import PATH_KAPPAS, PATH_SCHEDULE
    mesh, uniq, group, ch = character_mesh(folder)
    rest, faces = mesh.vertices, mesh.faces
    paths = swing_skeleton(ch.joints, ch.parents, n_frames=48, motion=motion, seed=0)
    q = unique_paths(paths, group, len(uniq))
    base = float(arap_energy(tps_baseline(rest, uniq, q), rest, faces).mean())
    arap = ARAPDeformer(rest, faces, torch.arange(len(uniq)))
    g, handles, Q = arap._guard, np.arange(len(uniq)), q.numpy()
    sol = arap.solve_report(q)
    ours = sol.vertices.numpy()
    gf = np.array(sol.guarded_frames, dtype=np.int64)
    if not gf.size:
        print(f"    {folder.name} {motion}: no guarded frames")
        return {}
    G = gf.size
    folded = arap.solve_report(q, iterations=300, flip_rounds=0).vertices.numpy()
    E = lambda X: g.energy(X) / base
    starts, t0 = {}, time.perf_counter()
    Xg = g.newton(ours[gf], np.ones((G, faces.shape[0]), dtype=bool), PATH_SCHEDULE)
    starts["guard"] = np.where(~g.inverted(Xg).any(1), E(Xg), np.inf)  # (the guard keeps the fewest it found)
    X, ok = g.handle_path(np.repeat(rest.numpy()[None], G, 0), Q[gf], handles)
    starts["rest"] = np.where(ok, E(X), np.inf)
    for name, order, step in (("previous", gf, 1), ("next", gf[::-1], -1)):
        e, prev = np.full(G, np.inf), None
        for f in order:
            if not 0 <= f - step < len(ours):  # (no neighbouring frame to start from: the clip's first or last)
                prev = (f, ours[f])
                continue
            if prev is None or prev[0] != f - step:  # the chain starts (again) from our mesh of the frame before
                prev = (f - step, ours[f - step])
            X, ok = g.handle_path(prev[1][None], Q[[f]], handles, kappas=PATH_KAPPAS[3:])
            if ok[0]:
                e[np.searchsorted(gf, f)], prev = E(X)[0], (f, X[0])
            else:
                prev = (f, ours[f])
        starts[name] = e
    dt = (time.perf_counter() - t0) / G
    bound = g.relaxation_bound(folded[gf]) / base
    names = list(starts)
    allE = np.stack([starts[k] for k in names])
    best, arg = allE.min(0), allE.argmin(0)
    e_ours, e_fold = E(ours), E(folded)
    fl_fold = flipped_triangles(torch.from_numpy(folded), rest, faces).numpy()
    row = {"frames": gf.tolist(), "starts": {k: v.tolist() for k, v in starts.items()}, "best": best.tolist(),
           "folded": e_fold[gf].tolist(), "bound": bound.tolist(), "ours": e_ours[gf].tolist()}
    clip = e_ours.copy()
    clip[gf] = np.minimum(best, e_ours[gf])
    head = f"    {'frame':>5} {'ours':>7} " + " ".join(f"{k:>8}" for k in names) + f" {'best':>7} {'folded (flips)':>15}"
    if use_igl:
        vi, _ = libigl_solve(rest, faces, q)
        vi = vi.numpy()
        per = arap_energy(torch.from_numpy(vi), rest, faces, per_triangle=True).numpy() / base
        fl_igl = flipped_triangles(torch.from_numpy(vi), rest, faces).numpy()
        inv = g.inverted(vi)
        row["libigl"], row["libigl_on_inverted"] = per.sum(1)[gf].tolist(), (per * inv).sum(1)[gf].tolist()
        head += f" {'libigl (flips)':>15} {'on inverted':>11}"
    print(head + f" {'bound':>7}")
    for i, f in enumerate(gf):
        line = (f"    {f:5d} {e_ours[f]:7.4f} " + " ".join(f"{v:8.4f}" for v in allE[:, i])
                + f" {best[i]:7.4f} {e_fold[f]:8.4f} ({fl_fold[f]:3d})")
        if use_igl:
            line += f" {per[f].sum():8.4f} ({fl_igl[f]:3d}) {row['libigl_on_inverted'][i]:11.4f}"
        print(line + f" {bound[i]:7.4f}")
    wins = {k: int((arg == j).sum()) for j, k in enumerate(names)}
    print(f"    clip E/TPS: ours {e_ours.mean():.4f}, best flip-free over the starts {clip.mean():.4f} (wins {wins}), "
          f"folded minimum {e_fold.mean():.4f}" + (f", libigl {per.sum(1).mean():.4f}" if use_igl else "")
          + f"; guarded frames: relaxation bound {bound.sum():.3f} against folded {e_fold[gf].sum():.3f}"
          f" (sums); the search {dt:.2f} s per guarded frame", flush=True)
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
    ap.add_argument("--flip-free-search", action="store_true", help="per guarded frame, the lowest flip-free "
                    "energy over several starts against the folded minimum, libigl and a lower bound (minutes; the "
                    "default iterations, whatever --iterations says)")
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
    if args.flip_free_search:
        for name in args.chars.split(","):
            for motion in args.motions.split(","):
                print(f"{name} {motion}: flip-free search (E/TPS per guarded frame)", flush=True)
                flip_free_search(DATA / name, motion, use_igl)
        return 0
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
