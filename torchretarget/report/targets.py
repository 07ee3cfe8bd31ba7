"""The targets the package states for its metrics, so a report can say "met" or "not met".

Each entry is ``dotted metrics key: Target(comparison, bound, source, readme)``; ``bound`` is a number
or ``"config:KEY"`` (a dotted key of the run's resolved config, e.g. the confidence threshold the
tracker warns at); ``source`` says where the target comes from. Only metrics listed here get a target
column entry: a number the package never promised is shown without one.

One source of truth: where README.md states the same target, ``readme`` is ``(anchor, quote)``: the
benchmark table's row of script ``anchor`` (its target column), or the README paragraph that begins
with ``anchor``, must contain ``quote``, and the quote's comparison and number (``%`` meaning hundredths)
must be this entry's (tests/report/test_targets.py checks both ways: a bound changed here or there
fails until the other follows).
"""
from __future__ import annotations

import operator
from typing import Any, Mapping, NamedTuple, Optional, Tuple, Union


class Target(NamedTuple):
    op: str  # "<", "<=", ">", ">="
    bound: Union[float, str]  # a number or "config:KEY"
    source: str
    readme: Optional[Tuple[str, str]] = None  # (anchor, quote): where README.md states it


TARGETS = {
    "capture.confidence_min": Target(">=", "config:capture.tracking.min_confidence",
                                     "the tracker warns below capture.tracking.min_confidence"),
    "capture.ground_truth.mean_error_pct_of_diagonal": Target(
        "<=", 1.0, "capture target, README benchmarks (issue 10)", ("Targets on the moderate clips", "mean <= 1.0")),
    "retarget.arap.flipped_triangles_max": Target("<=", 0, "no inverted triangles (ARAP flip guard)",
                                                  ("eval_arap.py", "0 flips")),
    "retarget.arap_vs_baseline_energy_ratio": Target("<", 1.0, "ARAP below the TPS baseline's distortion"),
    "retarget.motion.bone_length_ratio_min": Target(">=", 0.999, "skeleton mapping keeps bone lengths"),
    "retarget.motion.bone_length_ratio_max": Target("<=", 1.001, "skeleton mapping keeps bone lengths"),
    # rig_recovery (bench_rig_recovery.py, every clip): worst frame <= 0.5 %, mean < 0.1 % of the diagonal
    "vertex_error.max_relative": Target("<=", 0.005, "recovery target, README benchmarks (every clip <= 0.5 %)",
                                        ("bench_rig_recovery.py", "<= 0.5 %")),
    "vertex_error.mean_relative": Target("<", 0.001, "recovery target, README benchmarks (mean < 0.1 %)",
                                         ("bench_rig_recovery.py", "< 0.1 %")),
    # rig_retarget (eval_rig_retarget.py): worst vertex <= 2 % of the diagonal, span excess <= 0.35 rad
    "recovery.vertex_error.max_relative": Target("<=", 0.02, "rig_retarget target, README benchmarks (worst vertex "
                                                 "<= 2 %)", ("eval_rig_retarget.py", "<= 2 %")),
    "parameter_ranges.worst_rotation_excess": Target("<=", 0.35, "rig_retarget target, README benchmarks (span "
                                                     "excess)", ("eval_rig_retarget.py", "<= 0.35 rad")),
}

_OPS = {"<": operator.lt, "<=": operator.le, ">": operator.gt, ">=": operator.ge}


def lookup(data: Mapping, dotted: str) -> Any:
    """``data``'s value at a dotted key (``capture.tracking.min_confidence``), None where absent."""
    for part in dotted.split("."):
        if not isinstance(data, Mapping) or part not in data:
            return None
        data = data[part]
    return data


def target_for(key: str, value: Any, config: Mapping) -> Optional[Tuple[str, Optional[bool], str]]:
    """``(text, met, source)`` for a metric with a target (``met`` None when not comparable), else None."""
    entry = TARGETS.get(key)
    if entry is None:
        return None
    op, bound, source = entry.op, entry.bound, entry.source
    if isinstance(bound, str) and bound.startswith("config:"):
        bound = lookup(config, bound[len("config:"):])
    if not isinstance(bound, (int, float)) or isinstance(bound, bool):
        return None
    met = bool(_OPS[op](value, bound)) if isinstance(value, (int, float)) and not isinstance(value, bool) else None
    return f"{op} {bound:g}", met, source
