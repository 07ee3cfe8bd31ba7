"""The ``torchretarget`` command: a thin shell over the pipelines.

Errors of the user's making (:class:`RetargetError`) print one clear line and exit with status 2;
an interruption removes the partial output and exits with 130.
"""
from __future__ import annotations

import argparse
import sys
import warnings
from typing import Optional, Sequence

from .core.errors import InputError, RetargetError, RetargetWarning


def _override(text: str) -> str:
    """``--set`` values are ``KEY=VALUE`` in one argument (``--set k v`` would leave ``v`` dangling)."""
    key, eq, _ = text.partition("=")
    if not eq or not key.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE in one argument (e.g. run.seed=3), got {text!r}")
    return text


def _add_set(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE", type=_override,
                        help="override a config value, e.g. --set run.seed=3 (repeatable; the value is read as YAML; "
                             "a relative path resolves against CONFIG's folder)")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="torchretarget", description="Motion retargeting with PyTorch.")
    p.add_argument("--version", action="store_true", help="print the version and exit")
    sub = p.add_subparsers(dest="command")

    run = sub.add_parser("run", help="run the pipeline a config describes into a new run folder")
    run.add_argument("config", help="YAML config file")
    run.add_argument("--out", help="output folder (must not exist or be empty); default runs/NAME-TIMESTAMP")
    _add_set(run)
    run.add_argument("--no-progress", dest="progress", action="store_false",
                     help="hide progress bars (the same as --set run.progress=false)")

    val = sub.add_parser("validate", help="check a config and print it resolved, with every default")
    val.add_argument("config", help="YAML config file")
    _add_set(val)

    demo = sub.add_parser("demo", help="capture and retarget the built-in synthetic cartoon (no data needed)")
    demo.add_argument("--out", help="output folder; default runs/demo-TIMESTAMP")
    _add_set(demo)
    demo.add_argument("--no-progress", dest="progress", action="store_false", help="hide progress bars")

    ref = sub.add_parser("refine", help="apply keyframe edits to a finished run, into a new run folder (the old "
                                        "one is kept)")
    ref.add_argument("run_dir", metavar="RUN_DIR", help="a finished rig_recovery, rig_retarget or cartoon run folder")
    ref.add_argument("--key", dest="keys", action="append", default=[], metavar="FRAME:PARAM=VALUE",
                     help="hold PARAM at VALUE in FRAME (0-based; repeatable), e.g. --key 6:LowerLeg.L.rx=0.4; "
                          "for cartoon runs move a key-point: --key 6:l_hand=140,120 (pixels; the names of "
                          "capture.json)")
    ref.add_argument("--keys", dest="keys_file", metavar="FILE.yaml",
                     help="edits from a YAML file, FRAME: {NAME: VALUE} (VALUE: a number, or [x, y] for a key-point); "
                          "combines with --key")
    ref.add_argument("--out", help="output folder (must not exist or be empty); default RUN_DIR-refined-N")
    ref.add_argument("--propagate", choices=["rig", "transfer"], default="rig",
                     help="how the desired meshes follow the edits: rig (default: the rig's displacement of the "
                          "blended edits) or transfer (rig_retarget runs: motion transfer re-run with E5/E6)")
    ref.add_argument("--no-progress", dest="progress", action="store_false", help="hide progress bars")

    rep = sub.add_parser("report", help="write report.html again in finished run folders; with several runs "
                                        "(or --out) also an index page comparing them")
    rep.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="finished run folders")
    rep.add_argument("--out", help="the index page (FILE.html, or a folder for index.html); default index.html "
                                   "in the runs' common parent folder")

    bat = sub.add_parser("batch", help="run many configs (x a grid of overrides) as shots, each like `run`, "
                                       "side by side on Ray (local, or a cluster) or one after another")
    bat.add_argument("configs", nargs="+", metavar="CONFIG_OR_GLOB",
                     help="config files or glob patterns (expanded by torchretarget, so quote them on any shell)")
    bat.add_argument("--out", help="the batch folder: a run folder per shot, batch.json, index.html (default "
                                   "runs/batch; the same command again skips the shots already finished)")
    _add_set(bat)
    bat.add_argument("--grid", dest="grids", action="append", default=[], metavar="KEY=V1,V2",
                     help="one shot per value (repeatable: every combination), e.g. --grid recovery.wu=10,100")
    bat.add_argument("--ray", dest="address", metavar="ADDRESS",
                     help="join this Ray cluster (e.g. auto, ray://head:10001) instead of starting a local Ray")
    bat.add_argument("--workers", metavar="N",
                     help="CPUs of the local Ray (default: all); on a cluster, the most shots at once")
    bat.add_argument("--threads", metavar="N",
                     help="torch threads per shot (default 1 on Ray; torch's default with --no-ray)")
    bat.add_argument("--no-ray", dest="use_ray", action="store_false",
                     help="run the shots one after another in this process")
    bat.add_argument("--no-progress", dest="progress", action="store_false", help="hide the progress bar")

    sub.add_parser("tasks", help="list the tasks this installation can run")
    return p


def _print_summary(out, summary: dict) -> None:
    print(f"wrote {out}")
    for key, value in summary.items():
        print(f"  {key}: {value}")


def _common_parent(paths: Sequence[str]) -> str:
    import os
    return os.path.commonpath([os.path.dirname(os.path.abspath(p.rstrip("/\\"))) for p in paths])


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = _parser().parse_args(argv)
    if args.version:
        from . import __version__
        print(__version__)
        return 0
    if args.command is None:
        _parser().print_help()
        return 2
    # Our warnings are part of the output: one line each, no source line.
    warnings.formatwarning = lambda msg, cat, *a, **k: f"warning: {msg}\n" if issubclass(cat, RetargetWarning) \
        else f"{cat.__name__}: {msg}\n"
    try:
        from .config import available_tasks, config_from_data, dump_config, load_run_config
        from .pipelines import execute
        if args.command == "refine":
            from .core.keyframes import keys_from_file
            from .pipelines.refine import refine_run
            keys = list(args.keys) + (keys_from_file(args.keys_file) if args.keys_file else [])
            if not keys:
                raise InputError("refine: expected edits, got none: give --key FRAME:PARAM=VALUE or --keys FILE.yaml")
            out, summary = refine_run(args.run_dir, keys, args.out, progress=args.progress,
                                      propagate=args.propagate)
            _print_summary(out, summary)
            return 0
        if args.command == "report":
            from .report import write_index, write_report
            for run_dir in args.run_dirs:
                print(f"wrote {write_report(run_dir)}")
            if len(args.run_dirs) > 1 or args.out:
                print(f"wrote {write_index(args.run_dirs, args.out or _common_parent(args.run_dirs))}")
            return 0
        if args.command == "batch":
            from .batch import print_line, run_batch
            outcome = run_batch(args.configs, args.out, args.overrides, args.grids, args.address, args.workers,
                                args.threads, args.use_ray, args.progress, print_line)
            print(f"wrote {outcome.summary}" + (f" and {outcome.index}" if outcome.index else ""))
            if outcome.interrupted:
                return 130
            if outcome.failed:
                print(f"{len(outcome.failed)} of {len(outcome.results)} shots failed", file=sys.stderr)
                return 2
            return 0
        if args.command == "tasks":
            print("\n".join(available_tasks()))
            return 0
        if args.command == "demo":
            # capture the synthetic walk and retarget it onto the synthetic target character
            overrides = list(args.overrides) + ([] if args.progress else ["run.progress=false"])
            cfg = config_from_data({"task": "cartoon", "name": "demo", "target": {}}, None, overrides,
                                   source="demo")
            out, summary = execute(cfg, args.out)
            _print_summary(out, summary)
            return 0
        overrides = list(args.overrides)
        if not getattr(args, "progress", True):
            overrides.append("run.progress=false")
        # every input path named by the config (or a --set) exists: checked before anything runs
        cfg = load_run_config(args.config, overrides)
        if args.command == "validate":
            sys.stdout.write(dump_config(cfg))
            print(f"# {args.config}: valid {cfg.task} config", file=sys.stderr)
            return 0
        out, summary = execute(cfg, args.out)
        _print_summary(out, summary)
        return 0
    except RetargetError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: partial outputs were removed", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
