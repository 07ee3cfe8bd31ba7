"""Benchmark: rig parameter recovery on CesiumMan's walk, differentiable rig vs black-box adapter.

Both recover the same frames of the same rig (the default rig, 60 parameters) from the meshes of
the walk; the black-box adapter wraps the very same rig as a plain numpy callable, as a Maya or
Blender evaluator would be, with central finite differences. Prints the error each reaches, the
time per frame, the ratio, and the frames per second of the differentiable rig over the whole walk.

Targets (issue 4): ratio >= 20x at equal error, >= 30 frames/s on 2 cores. The machine may be shared:
each timing is the best of --repeat runs, and CPU time is printed next to wall time.

    python scripts/bench_rig_recovery.py [--frames 61] [--bb-frames 8] [--repeat 3] [--threads 1]
    python scripts/bench_rig_recovery.py --clips [--fps 30]   # also: every clip of every file in rigged/
    python scripts/bench_rig_recovery.py --first-frame Running [Walking ...] [--repeat 2]

``--clips`` recovers every animation of every file in ``../shared/data/rigged/`` with the file's
default rig (the meshes are the clip as glTF plays it, frame 0 given) and prints, per clip, the worst
frame's and the mean per-frame max vertex error relative to the diagonal (issue 11: <= 0.5 % and
< 0.1 %) and the frames per second.

``--first-frame CLIP...`` times RobotExpressive -> Casual Female's first-frame solve (the example
config, whole clip) in alternate rounds: the rule before issue 13's session 7 (both preconditioners,
300 iterations each, the better kept) against ``solve_first_frame`` now (the diagonal probed 50
iterations first); prints the best wall time of each, their ratio and both kept errors.
"""
from __future__ import annotations

import argparse
import pathlib
import sys
import time
import warnings

import torch

ROOT = pathlib.Path(__file__).resolve().parents[1]
MODEL = ROOT.parent / "shared" / "data" / "rigged" / "CesiumMan.glb"


def timed(fn, repeat):
    best = None
    for _ in range(repeat):
        w, c = time.perf_counter(), time.process_time()
        out = fn()
        w, c = time.perf_counter() - w, time.process_time() - c
        if best is None or w < best[1]:
            best = (out, w, c)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default=str(MODEL))
    ap.add_argument("--frames", type=int, default=61, help="frames of the walk for the frames-per-second run")
    ap.add_argument("--bb-frames", type=int, default=8, help="frames both rigs recover for the ratio")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1, help="torch threads during the solves")
    ap.add_argument("--clips", action="store_true", help="also recover every clip of every file in rigged/")
    ap.add_argument("--fps", type=float, default=30.0, help="sampling rate of the clips for --clips")
    ap.add_argument("--only-clips", action="store_true", help="skip the CesiumMan comparison, run --clips")
    ap.add_argument("--ws", type=float, default=None, 
                    help="temporal weight for --clips (default: recover_rig_params's)")
    ap.add_argument("--files", nargs="*", default=None, help="file names in rigged/ for --clips (default: all)")
    ap.add_argument("--first-frame", nargs="+", default=None, metavar="CLIP",
                    help="only time the first-frame solve of these RobotExpressive clips, old rule vs now")
    args = ap.parse_args()
    if args.first_frame:
        return first_frame(args)
    if args.only_clips:
        return every_clip(args)

    from torchretarget import recover_rig_params
    from torchretarget.core.errors import RetargetWarning
    from torchretarget.rig import BlackBoxRig, load_rig, sample_animation

    rig = load_rig(args.model)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RetargetWarning)
        params, verts = sample_animation(args.model, rig=rig)
    params, verts = params[:args.frames], verts[:args.frames]
    print(f"model {pathlib.Path(args.model).name}: {rig.n_vertices} vertices, {rig.n_joints} joints, "
          f"{rig.n_params} parameters; walk {len(params)} frames at 30 fps; torch threads {args.threads}")

    def fn(p):  # one parameter vector -> numpy arrays, like an external evaluator
        with torch.no_grad():
            out = rig.forward(torch.as_tensor(p, dtype=torch.float32))
        return out.vertices[0].double().numpy(), out.joints[0].double().numpy()

    def fn_batched(p):
        with torch.no_grad():
            out = rig.forward(torch.as_tensor(p, dtype=torch.float32))
        return out.vertices.double().numpy(), out.joints.double().numpy()

    common = dict(lower=rig.lower, upper=rig.upper, param_scale=rig.param_scale, bone_pairs=rig.bone_pairs,
                  step=1e-3, dtype=torch.float32)
    bb = BlackBoxRig(fn, rig.param_names, rig.default_params(), **common)
    bbb = BlackBoxRig(fn_batched, rig.param_names, rig.default_params(), batched=True, **common)

    solve = lambda r, n: recover_rig_params(r, verts[:n], params[0], progress=False, threads=args.threads)  # noqa
    solve(rig, 3)  # warm-up: first LBFGS step imports parts of torch

    n = min(args.bb_frames, len(params))
    res_d, wall_d, cpu_d = timed(lambda: solve(rig, n), args.repeat)
    res_b, wall_b, cpu_b = timed(lambda: solve(bb, n), 1)
    res_bb, wall_bb, cpu_bb = timed(lambda: solve(bbb, n), 1)
    per = lambda w: w / (n - 1) * 1e3  # noqa: E731
    print(f"\nsame {n} frames (frame 0 given), max vertex error / bounding-box diagonal:")
    print(f"  differentiable rig        {res_d.relative_error.max() * 100:.3f} %  {per(wall_d):8.1f} ms/frame "
          f"(cpu {per(cpu_d):.1f})  evaluations {int(res_d.evaluations.sum())}")
    print(f"  black box, finite diff.   {res_b.relative_error.max() * 100:.3f} %  {per(wall_b):8.1f} ms/frame "
          f"(cpu {per(cpu_b):.1f})  rig calls {bb.evaluations}")
    print(f"  black box, batched FD     {res_bb.relative_error.max() * 100:.3f} %  {per(wall_bb):8.1f} ms/frame "
          f"(cpu {per(cpu_bb):.1f})  rig calls {bbb.evaluations}")
    print(f"  ratio black box / differentiable: {wall_b / wall_d:.1f}x (target >= 20x), "
          f"batched: {wall_bb / wall_d:.1f}x")

    res_f, wall_f, cpu_f = timed(lambda: solve(rig, len(params)), args.repeat)
    fps = (len(params) - 1) / wall_f
    print(f"\nwhole walk ({len(params)} frames), differentiable rig: {fps:.1f} frames/s wall "
          f"({(len(params) - 1) / cpu_f:.1f} per cpu-second; target >= 30), max error "
          f"{res_f.relative_error.max() * 100:.3f} %, mean iterations {res_f.iterations[1:].float().mean():.1f}")
    if args.clips:
        every_clip(args)


def every_clip(args) -> None:
    from torchretarget import recover_rig_params
    from torchretarget.rig import load_rig, sample_animation

    kw = {} if args.ws is None else {"ws": args.ws}
    print(f"\nevery clip, default rig, {args.fps:g} fps, default settings {kw or ''}, frame 0 given; error = per-frame "
          "max vertex error / diagonal")
    print(f"{'file':28s} {'clip':16s} {'P':>4s} {'frames':>6s} {'worst %':>8s} {'mean %':>8s} {'frames/s':>8s}")
    worst_all, failed = 0.0, []
    for path in sorted((ROOT.parent / "shared" / "data" / "rigged").glob("*.glb")):
        if args.files and path.name not in args.files:
            continue
        rig = load_rig(path)
        for anim in rig.model.animations:
            params, verts = sample_animation(path, anim.name, fps=args.fps, rig=rig)
            w = time.perf_counter()
            res = recover_rig_params(rig, verts, params[0], progress=False, threads=args.threads, **kw)
            w = time.perf_counter() - w
            err = res.relative_error[1:] if len(params) > 1 else res.relative_error
            worst, mean = float(err.max()), float(err.mean())
            worst_all = max(worst_all, worst)
            if worst > 0.005 or mean >= 0.001:
                failed.append(f"{path.name}:{anim.name}")
            print(f"{path.name:28s} {anim.name:16s} {rig.n_params:4d} {len(params):6d} {worst * 100:8.3f} "
                  f"{mean * 100:8.4f} {(len(params) - 1) / max(w, 1e-9):8.1f}", flush=True)
    print(f"worst frame of all clips: {worst_all * 100:.3f} %; clips off target (worst > 0.5 % or mean >= 0.1 %): "
          f"{', '.join(failed) or 'none'}")


def first_frame(args) -> None:
    import logging
    import tempfile

    from torchretarget.config.loader import load_config
    from torchretarget.core.errors import RetargetWarning
    from torchretarget.pipelines import rig_retarget
    from torchretarget.recover import first_frame as ff

    class Captured(Exception):
        pass

    def both_full(rig, start, desired, *, max_iter, precondition, **options):  # the rule before
        with torch.no_grad():
            frames = torch.cat([rig.forward(start).vertices, desired.reshape(1, *desired.shape[-2:])])
        options = dict(options, max_iter=max(max_iter, ff.FIRST_FRAME_MIN_ITER), progress=False)
        rs = [ff.recover_rig_params(rig, frames, start, precondition=p, **options)
              for p in dict.fromkeys((precondition, "diagonal"))]
        return min(rs, key=lambda r: float(r.relative_error[1]))

    print(f"first-frame solve, RobotExpressive -> Casual Female (whole clip), best of {args.repeat} alternate rounds")
    for clip in args.first_frame:
        cfg = load_config(ROOT / "configs" / "rig_retarget_robot_to_female.yaml",
                          [f"source.animation={clip}", "source.stop=null", "output.gif=false", "output.glb=false",
                           "output.curves=false", "run.progress=false"])
        got = {}

        def capture(rig, start, desired, **kw):
            got.update(rig=rig, start=start, desired=desired, kw=kw)
            raise Captured

        real, rig_retarget._solve_first = rig_retarget._solve_first, capture
        try:
            with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
                warnings.simplefilter("ignore", RetargetWarning)
                rig_retarget.run(cfg, pathlib.Path(tmp), logging.getLogger("bench"))
        except Captured:
            pass
        finally:
            rig_retarget._solve_first = real
        if "kw" not in got:
            sys.exit(f"error: --first-frame {clip}: the config never reached the first-frame solve "
                     "(does this config solve the first frame?)")
        kw = dict(got["kw"], max_iter=got["kw"].get("max_iter", 100),
                  precondition=got["kw"].get("precondition", "gauss_newton"))
        best = {"before": (None, float("inf")), "now": (None, float("inf"))}
        for _ in range(args.repeat):
            for name, fn in (("before", both_full), ("now", ff.solve_first_frame)):
                w = time.perf_counter()
                r = fn(got["rig"], got["start"], got["desired"], **kw)
                w = time.perf_counter() - w
                if w < best[name][1]:
                    best[name] = (r, w)
        (rb, wb), (rn, wn) = best["before"], best["now"]
        same = bool(torch.equal(rb.params[1], rn.params[1]))
        print(f"  {clip:10s} before {wb:6.2f} s ({100 * float(rb.relative_error[1]):.3f} %)  now {wn:6.2f} s "
              f"({100 * float(rn.relative_error[1]):.3f} %)  ratio {wb / wn:.2f}x  same parameters: {same}", flush=True)


if __name__ == "__main__":
    main()
