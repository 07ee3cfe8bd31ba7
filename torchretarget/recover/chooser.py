"""The automatic parameter chooser (``recovery.parameters: auto``): which rig parameters to solve.

The rig-space thesis has artists pick the parameters to solve by hand (73 of Nezha's 603 for a
walk, Table 4.1) and names an automatic chooser as future work (chapter 5): with every parameter
free, the meshes fit while neighbouring parameters cancel each other (a root turning one way and
the body the other, an abdomen twist undone by the torso), curves an animator cannot key on.

The chooser reads what the source animation moves. For each target parameter ``J.c`` (any
channel: rotations ``rx/ry/rz``, translations ``tx/ty/tz``, morph weights) whose name the source
rig also has, it measures the source's span of that parameter over the clip, in the parameter's
scale units (radians; 1 % of the diagonal for lengths; weights):

* **moving** (span above ``threshold``): solved on every frame;
* **static but posed** (the clip holds it away from the rig's rest value): solved on the first
  frame only (which places the static offset), then held;
* **still** (neither): held at its first-frame value.

Target parameters the source has no counterpart for (a joint or channel the source rig lacks)
are solved: nothing says they stay still, and the recovery's small prior towards the first
frame (``recovery.prior``) settles what the meshes leave free. Without a source rig (a mesh
sequence) every parameter is solved.
"""
from __future__ import annotations

import dataclasses
from typing import Dict, List, Optional

import torch


@dataclasses.dataclass
class ParameterChoice:
    """What :func:`choose_parameters` returns.

    Attributes:
        solve: names solved on every frame (after the first).
        solve_first: names solved on the first frame (``solve`` plus the static but posed ones).
        held: names held at their first-frame values.
        source_span: ``{name: span}`` of the source's counterparts, in parameter-scale units.
        reason: ``{name: "moving" | "posed" | "still" | "no source counterpart"}``.
    """

    solve: List[str]
    solve_first: List[str]
    held: List[str]
    source_span: Dict[str, float]
    reason: Dict[str, str]

    def prior_weights(self, names: List[str], prior: float, hold: float, first_frame: bool = False) -> torch.Tensor:
        """``(P,)`` per-parameter prior weights for a soft hold: ``hold`` for the held parameters (on
        the first frame: the still ones only), ``prior`` for the others."""
        held = set(self.held) if not first_frame else {n for n in self.held if self.reason[n] == "still"}
        return torch.tensor([hold if n in held else prior for n in names], dtype=torch.float64)

    def summary(self) -> dict:
        counts: Dict[str, int] = {}
        for r in self.reason.values():
            counts[r] = counts.get(r, 0) + 1
        return {"solved": len(self.solve), "solved_first_frame": len(self.solve_first), "held": len(self.held),
                "reasons": counts, "held_names": self.held}


def choose_parameters(target_rig, source_rig=None, source_params: Optional[torch.Tensor] = None, *,
                      threshold: float = 0.02) -> ParameterChoice:
    """Choose the target parameters to solve from what the source animation moves.

    Args:
        target_rig: the target :class:`~torchretarget.rig.Rig` (its ``param_names``, ``param_scale``).
        source_rig: the source rig (None: a mesh sequence; every parameter is solved).
        source_params: ``(F, Ps)`` the source animation as its rig's parameters
            (:meth:`~torchretarget.rig.Rig.params_from_animation`).
        threshold: smallest span (parameter-scale units: radians, 1 % of the diagonal, weights)
            that counts as motion.

    Returns:
        :class:`ParameterChoice`.
    """
    names = list(target_rig.param_names)
    if source_rig is None or source_params is None:
        return ParameterChoice(names, names, [], {}, {n: "no source counterpart" for n in names})
    sp = source_params.double()
    s_index = {n: i for i, n in enumerate(source_rig.param_names)}
    s_scale = source_rig.param_scale.double()
    s_rest = source_rig.default_params().double()
    span, reason = {}, {}
    solve, first, held = [], [], []
    for n in names:
        i = s_index.get(n)
        if i is None:
            reason[n] = "no source counterpart"
            solve.append(n)
            first.append(n)
            continue
        col = sp[:, i] / s_scale[i]
        span[n] = float(col.max() - col.min())
        offset = float((col - s_rest[i] / s_scale[i]).abs().max())
        if span[n] > threshold:
            reason[n] = "moving"
            solve.append(n)
            first.append(n)
        elif offset > threshold:
            reason[n] = "posed"
            first.append(n)
            held.append(n)
        else:
            reason[n] = "still"
            held.append(n)
    return ParameterChoice(solve, first, held, span, reason)
