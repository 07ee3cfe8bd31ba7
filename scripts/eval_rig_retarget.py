"""Evaluate rig-space retargeting (issue 13's figures) on RobotExpressive's clips onto Casual Female.

Per clip, runs ``task: rig_retarget`` with the example config (and any ``--set`` overrides) and prints:
the worst excess of a recovered rotation parameter's span over its source counterpart's (joints both
skeletons share, the source's rotations about the target joint's axes; in brackets about each rig's own
axes; target <= 0.35 rad) and which one, the source's and the recovered first/last frame
difference (target: recovered <= source + 0.05 rad when the source loops), the recovered-vs-desired
worst vertex (% of the diagonal; target <= 2 %), the desired meshes' edge-stretch p95 against the
source's (target <= 1.5x), and foot skate of source and target (% of leg length per planted frame;
target <= source + 1). Writes one JSON with everything to ``--out``.

``--reach K`` also bounds, on the K frames with the worst recovered vertex, what the rig can reach with
every parameter free (``torchretarget.recover.reach.rig_reach``): the worst vertex of the least-squares
fit and the range ``[minimax_lower, minimax_upper]`` in which the rig's best worst vertex lies; the
part of the recovered error below ``minimax_lower`` is the desired meshes' (a shape the skinning cannot
make), the rest the recovery's energy's (least squares, bone lengths, smoothing, the prior).

    python scripts/eval_rig_retarget.py [--clips Walking Running ...] [--set source.stop=12] [--reach 1] [--out eval.json]

Re-run it after a rig change: the measurement is the script, not the numbers in the README.
"""
from __future__ import annotations

import argparse
import json
import logging
import pathlib
import sys
import tempfile
import time
import warnings

ROOT = pathlib.Path(__file__).resolve().parents[1]
CLIPS = ["Walking", "Running", "Dance", "Jump", "Wave", "Punch"]


def evaluate(clip: str, sets: list, config: pathlib.Path, reach: int = 0, keep=None, reach_free: bool = False) -> dict:
    from torchretarget.config.loader import load_config
    from torchretarget.core.errors import RetargetWarning
    from torchretarget.pipelines import rig_retarget

    # quoted: YAML reads a bare No or Yes (two of the clips) as a boolean
    cfg = load_config(config, [f"source.animation={json.dumps(clip)}", "output.gif=false", "output.glb=false",
                               "output.curves=false", "run.progress=false", *sets])
    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore", RetargetWarning)
        t0 = time.perf_counter()
        rig_retarget.run(cfg, pathlib.Path(tmp), logging.getLogger("eval"))
        m = json.loads((pathlib.Path(tmp) / "metrics.json").read_text())
        m["seconds_wall"] = time.perf_counter() - t0
        if reach:
            m["reach"] = rig_reach_worst(cfg, pathlib.Path(tmp) / "transfer.npz", reach)
            if reach_free:  # the same frames with what the chooser holds held: what the moving ones reach
                params = m["recovery"]["parameters"]
                held = set(params.get("held_on_clip", [])) | set(params.get("held_redundant", []))
                solved = json.loads((pathlib.Path(tmp) / "rig_params.json").read_text())["solved"]
                m["reach_free"] = rig_reach_worst(cfg, pathlib.Path(tmp) / "transfer.npz", reach,
                                                  [n for n in solved if n not in held])
        if keep is not None:  # the run folder (transfer.npz: desired and recovered meshes) for a closer look
            import shutil
            shutil.copytree(tmp, pathlib.Path(keep) / clip, dirs_exist_ok=True)
    return m


def rig_reach_worst(cfg, npz: pathlib.Path, k: int, solve=None) -> list:
    """``rig_reach`` on the ``k`` frames whose recovered worst vertex is largest, each with its frame index;
    ``solve``: the parameter names that move (None: all)."""
    import numpy as np
    import torch

    from torchretarget.recover.reach import rig_reach
    from torchretarget.rig import load_rig

    rig = load_rig(cfg.target.path, cfg.target.controllers).to(torch.float64)
    z = np.load(npz)
    desired, params = torch.from_numpy(z["desired"]).double(), torch.from_numpy(z["params"]).double()
    with torch.no_grad():
        worst = torch.stack([(rig.forward(params[f:f + 1]).vertices[0] - desired[f]).norm(dim=-1).max()
                             for f in range(params.shape[0])])
    frames = torch.argsort(worst, descending=True)[:k].tolist()
    return [{"frame": f, **r} for f, r in zip(frames, rig_reach(rig, desired[frames], params[frames], solve=solve))]


def row(clip: str, m: dict) -> dict:
    rec, tr = m["recovery"], m["transfer"]
    loop, ranges, skate = rec["loop"], m["parameter_ranges"] or {}, m["foot_skate"] or {}
    p95, p95_src = tr["edge_stretch"]["p95"], tr["source_edge_stretch"]["p95"]
    return {"clip": clip, "frames": m["frames"],
            "worst_span_excess_rad": ranges.get("worst_rotation_excess"),
            "worst_span_parameter": ranges.get("worst_rotation_parameter"),
            "worst_span_excess_raw_rad": ranges.get("worst_rotation_excess_raw"),
            "worst_span_parameter_raw": ranges.get("worst_rotation_parameter_raw"),
            "source_first_last": loop.get("source_first_last"), "recovered_first_last": loop["recovered_first_last"],
            "source_loops": loop["source_loop"], "periodic": loop["periodic"],
            "worst_vertex_pct": 100 * rec["vertex_error"]["max_relative"],
            "mean_vertex_pct": 100 * rec["vertex_error"]["mean_relative"],
            "desired_stretch_p95": p95, "source_stretch_p95": p95_src, "stretch_ratio": p95 / max(p95_src, 1e-12),
            "recovered_stretch_p95": tr.get("recovered_edge_stretch", {}).get("p95"),
            "skate_source_pct": skate.get("source"), "skate_target_pct": skate.get("target"),
            "solved": rec["parameters"].get("solved"), "seconds": m["seconds_wall"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", nargs="+", default=CLIPS)
    ap.add_argument("--config", default=str(ROOT / "configs" / "rig_retarget_robot_to_female.yaml"))
    ap.add_argument("--set", action="append", default=["source.stop=null"], dest="sets",
                    help="config override KEY=VALUE (repeatable; default source.stop=null: whole clips)")
    ap.add_argument("--out", default=None, help="write every clip's metrics and the table rows as JSON")
    ap.add_argument("--reach", type=int, default=0, metavar="K",
                    help="bound what the rig reaches on the K worst frames of each clip (slow: about 20 s a frame)")
    ap.add_argument("--reach-free", action="store_true",
                    help="with --reach: also with what the chooser holds on the clip held (held, slow, redundant): "
                         "how far the parameters the source moves reach alone")
    ap.add_argument("--keep", default=None, metavar="DIR", help="keep each clip's run folder as DIR/<clip>")
    args = ap.parse_args()
    if args.reach_free and not args.reach:
        ap.error("--reach-free: expected with --reach K (it bounds the same K worst frames), got no --reach")
    rows, full = [], {}
    fmt = lambda x, f: "-" if x is None else format(x, f)  # noqa: E731
    print("clip      frames  span+ rad (param) [own axes]                      first/last src rec   worst %  mean %  "
          "stretch p95 des/src "
          "(x)   skate src/tgt %   s")
    for clip in args.clips:
        try:
            m = evaluate(clip, args.sets, pathlib.Path(args.config), args.reach, args.keep, args.reach_free)
        except Exception as exc:  # report and go on: "all clips run without error" is one of the figures
            print(f"{clip:9s} ERROR {type(exc).__name__}: {exc}")
            rows.append({"clip": clip, "error": f"{type(exc).__name__}: {exc}"})
            continue
        r = row(clip, m)
        rows.append(r)
        full[clip] = m
        print(f"{clip:9s} {r['frames']:5d}  {fmt(r['worst_span_excess_rad'], '5.2f')} ({str(r['worst_span_parameter']):14s})"
              f" [{fmt(r['worst_span_excess_raw_rad'], '5.2f')} {str(r['worst_span_parameter_raw']):14s}]"
              f"   {fmt(r['source_first_last'], '5.2f')} {r['recovered_first_last']:5.2f}{' loop' if r['source_loops'] else '     '}"
              f"  {r['worst_vertex_pct']:6.2f}  {r['mean_vertex_pct']:6.2f}  {r['desired_stretch_p95']:6.3f}/"
              f"{r['source_stretch_p95']:6.3f} ({r['stretch_ratio']:4.1f})  {fmt(r['skate_source_pct'], '5.2f')}/"
              f"{fmt(r['skate_target_pct'], '5.2f')}  {r['seconds']:5.1f}", flush=True)
        for q in m.get("reach", []) + [dict(q, free=True) for q in m.get("reach_free", [])]:
            print(f"{'':9s} reach{' (moving only)' if q.get('free') else ''}, frame {q['frame']:3d}: recovered "
                  f"{100 * q['start']:.2f} %, least squares "
                  f"{100 * q['least_squares']:.2f} %, best worst vertex in [{100 * q['minimax_lower']:.2f}, "
                  f"{100 * q['minimax_upper']:.2f}] % (its mean {100 * q['minimax_mean']:.2f} %)", flush=True)
    if args.out:
        pathlib.Path(args.out).write_text(json.dumps({"rows": rows, "metrics": full, "sets": args.sets}, indent=1))
    sys.exit(1 if any("error" in r for r in rows) else 0)


if __name__ == "__main__":
    main()
