"""Benchmark: a single-keyframe edit on a 100-frame clip recomputes only its span (issue 6, target >= 5x).

CesiumMan's walk (default rig, 60 parameters; 100 frames sampled at 50 fps over its 2 s walk), desired
meshes from the walk. Baseline: re-running the whole clip's recovery (``recover_rig_params``, the
per-frame solver with its accelerations). Refinement: one edit at frame 50 of a clip whose earlier
refinements left keyframes every ``--key-every`` frames, so the edit touches the two spans next to
frame 50 only. Also printed: the same edit with frame 0 as the only keyframe (then the whole clip is
one span pair and every frame is recomputed, so no speed-up is expected). Each timing is the best of
``--repeat`` runs; ratios come from this run only.

    python scripts/bench_refine.py [--model PATH] [--frames 100] [--key-every 10] [--repeat 3]
"""
from __future__ import annotations

import argparse
import pathlib
import time
import warnings


ROOT = pathlib.Path(__file__).resolve().parents[1]
MODEL = ROOT.parent / "shared" / "data" / "rigged" / "CesiumMan.glb"


def best_of(fn, repeat):
    best = None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        t = time.perf_counter() - t
        if best is None or t < best[1]:
            best = (out, t)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default=str(MODEL), help="rigged glTF (default CesiumMan; 'synthetic': the cylinder)")
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--key-every", type=int, default=10)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()

    from torchretarget import recover_rig_params
    from torchretarget.core.errors import RetargetWarning
    from torchretarget.recover.refine import refine_rig_params
    from torchretarget.rig import load_rig, sample_animation

    model = args.model
    if model == "synthetic" or not pathlib.Path(model).is_file():
        import tempfile
        from torchretarget.synthetic.rig import rigged_cylinder_glb
        print(f"model: synthetic cylinder ({model} not found)" if model != "synthetic" else "model: synthetic cylinder")
        model = rigged_cylinder_glb(pathlib.Path(tempfile.mkdtemp()) / "cyl.glb")
    rig = load_rig(model)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RetargetWarning)
        params, verts = sample_animation(model, rig=rig, fps=30)
        duration = (params.shape[0] - 1) / 30.0
        params, verts = sample_animation(model, rig=rig, fps=(args.frames - 1) / duration)
    params, verts = params[:args.frames], verts[:args.frames]
    n = params.shape[0]
    print(f"{pathlib.Path(model).name}: {n} frames, {rig.n_params} parameters, {rig.n_vertices} vertices, "
          f"torch threads {args.threads}")

    full, t_full = best_of(lambda: recover_rig_params(rig, verts, params[0], threads=args.threads, progress=False),
                           args.repeat)
    print(f"whole-clip recovery: {t_full:.3f} s ({(n - 1) / t_full:.1f} frames/s), max error "
          f"{float(full.relative_error.max()) * 100:.3f} % of the diagonal")
    k = n // 2
    # the joint with the largest range of motion: a visible edit
    rot = [i for i, u in enumerate(rig.param_units) if u == "rad"] if hasattr(rig, "param_units") else \
        list(range(rig.n_params))
    i = max(rot, key=lambda j: float(full.params[:, j].max() - full.params[:, j].min()))
    value = float(full.params[k, i]) + 0.2
    value = min(max(value, float(rig.lower[i])), float(rig.upper[i]))
    edit = {k: {rig.param_names[i]: value}}
    keys = [f for f in range(0, n, args.key_every) if f != k]
    ref, t_ref = best_of(lambda: refine_rig_params(rig, verts, full.params, edit, previous_keyframes=keys,
                                                   threads=args.threads, progress=False), args.repeat)
    err = (rig.forward(ref.params).vertices - ref.desired).norm(dim=-1).max() / rig.diagonal
    print(f"edit {rig.param_names[i]} at frame {k} (+0.2), keyframes every {args.key_every}: "
          f"{len(ref.recomputed)} frames recomputed ({ref.recomputed[0]}..{ref.recomputed[-1]}), {t_ref:.3f} s, "
          f"iterations {ref.iterations}, max error vs propagated meshes {float(err) * 100:.3f} %")
    print(f"ratio whole-clip recovery / span refinement: {t_full / t_ref:.1f}x (target >= 5x)")
    one, t_one = best_of(lambda: refine_rig_params(rig, verts, full.params, edit, threads=args.threads,
                                                   progress=False), 1)
    print(f"same edit, frame 0 the only keyframe: {len(one.recomputed)} frames recomputed, {t_one:.3f} s "
          f"(ratio {t_full / t_one:.1f}x: the whole clip is affected)")


if __name__ == "__main__":
    main()
