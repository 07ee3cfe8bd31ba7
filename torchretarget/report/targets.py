"""The targets the package states for its metrics, so a report can say "met" or "not met".

Each entry is ``dotted metrics key: (comparison, bound, where the target comes from)``; ``bound``
is a number or ``"config:KEY"`` (a dotted key of the run's resolved config, e.g. the confidence
threshold the tracker warns at). Only metrics listed here get a target column entry: a number
the package never promised is shown without one.
"""
from __future__ import annotations

import operator
from typing import Any, Mapping, Optional, Tuple

TARGETS = {
    "capture.confidence_min": (">=", "config:capture.tracking.min_confidence",
                               "the tracker warns below capture.tracking.min_confidence"),
    "capture.ground_truth.mean_error_pct_of_diagonal": ("<=", 1.0, "capture target, README benchmarks (issue 10)"),
    "retarget.arap.flipped_triangles_max": ("<=", 0, "no inverted triangles (ARAP flip guard)"),
    "retarget.arap_vs_baseline_energy_ratio": ("<", 1.0, "ARAP below the TPS baseline's distortion"),
    "retarget.motion.bone_length_ratio_min": (">=", 0.999, "skeleton mapping keeps bone lengths"),
    "retarget.motion.bone_length_ratio_max": ("<=", 1.001, "skeleton mapping keeps bone lengths"),
    # rig_recovery (bench_rig_recovery.py, every clip): worst frame <= 0.5 %, mean < 0.1 % of the diagonal
    "vertex_error.max_relative": ("<=", 0.005, "recovery target, README benchmarks (every clip <= 0.5 %)"),
    "vertex_error.mean_relative": ("<", 0.001, "recovery target, README benchmarks (mean < 0.1 %)"),
    # rig_retarget (eval_rig_retarget.py): worst vertex <= 2 % of the diagonal, span excess <= 0.35 rad
    "recovery.vertex_error.max_relative": ("<=", 0.02, "rig_retarget target, README benchmarks (worst vertex <= 2 %)"),
    "parameter_ranges.worst_rotation_excess": ("<=", 0.35, "rig_retarget target, README benchmarks (span excess)"),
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
    op, bound, source = entry
    if isinstance(bound, str) and bound.startswith("config:"):
        bound = lookup(config, bound[len("config:"):])
    if not isinstance(bound, (int, float)) or isinstance(bound, bool):
        return None
    met = bool(_OPS[op](value, bound)) if isinstance(value, (int, float)) and not isinstance(value, bool) else None
    return f"{op} {bound:g}", met, source
