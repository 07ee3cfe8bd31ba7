"""The automatic parameter chooser (``recovery.parameters: auto``): which rig parameters to solve.

The rig-space thesis has artists pick the parameters to solve by hand (73 of Nezha's 603 for a
walk, Table 4.1) and names an automatic chooser as future work (chapter 5): with every parameter
free, the meshes fit while neighbouring parameters cancel each other (a root turning one way and
the body the other, an abdomen twist undone by the torso), curves an animator cannot key on.

The chooser reads what the source animation moves. For each target parameter ``J.c`` (any
channel: rotations ``rx/ry/rz``, translations ``tx/ty/tz``, morph weights) whose name the source
rig also has, it measures the source's span of that parameter over the clip, in the parameter's
scale units (radians; 1 % of the diagonal for lengths; weights). Rotations and translations are
first expressed in the target joint's own axes: two rigs' joints of one name need not share
local frames (a robot's leg bone and a woman's), so the source's rotation vector ``w_s`` (in its
joint's bind frame ``W_s``) counts as ``W_t^T W_s w_s`` about the target's axes (translations
likewise, in the parents' bind frames):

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

    def prior_weights(self, names: List[str], prior: float, hold: float, first_frame: bool = False,
                      moving: Optional[float] = None, slow_below: float = 0.0) -> torch.Tensor:
        """``(P,)`` per-parameter prior weights for a soft hold: ``hold`` for the held parameters (on
        the first frame: the still ones only), ``prior`` for the others; ``moving`` (None: ``prior``)
        for the rotations the source moves (``recovery.prior_to: motion``'s pull towards its motion),
        ``hold`` for those it moves by less than ``slow_below`` (scale units): nearly still, they are
        held as firmly as the still ones, along the source's small motion."""
        held = set(self.held) if not first_frame else {n for n in self.held if self.reason[n] == "still"}
        slow = set(self.slow(slow_below))
        moving = prior if moving is None else moving

        def weight(n):
            if n in held or n in slow:
                return hold
            return moving if self.reason.get(n) == "moving" and _is_rotation(n) else prior
        return torch.tensor([weight(n) for n in names], dtype=torch.float64)

    def slow(self, slow_below: float) -> List[str]:
        """The rotations the source moves by less than ``slow_below`` (scale units): nearly still."""
        return [n for n in self.solve if self.reason.get(n) == "moving" and _is_rotation(n)
                and self.source_span[n] < slow_below]

    def held_names(self, slow_below: float = 0.0) -> List[str]:
        """What :meth:`prior_weights` holds on the clip's frames (with ``hold``): the held parameters and the
        slow rotations; the reweighted rounds hold them exactly (``recover_rig_params(reweight_hold=...)``)."""
        return list(self.held) + self.slow(slow_below)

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
    mapped = _in_target_axes(target_rig, source_rig, sp - s_rest, s_index)
    span, reason = {}, {}
    solve, first, held = [], [], []
    for n in names:
        i = s_index.get(n)
        if i is None:
            reason[n] = "no source counterpart"
            solve.append(n)
            first.append(n)
            continue
        col = (mapped[n] if n in mapped else sp[:, i] - s_rest[i]) / s_scale[i]
        span[n] = float(col.max() - col.min())
        offset = float(col.abs().max())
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


_CHANNELS = ("rx", "ry", "rz", "tx", "ty", "tz")


def _is_rotation(name: str) -> bool:
    return name.rsplit(".", 1)[-1] in _CHANNELS[:3]


def redundant_parameters(rig) -> List[str]:
    """Rotation and translation parameters of joints whose motion other parameters reproduce exactly.

    A joint that skins no vertex, and each of whose children that moves skinned vertices has all six
    channels ``rx ry rz tx ty tz`` of its own, only carries those children: any pose of it is undone
    by theirs (Casual Female's root ``Bone``: its feet and ``Body`` have their own rotations and
    translations). Solved, it opens an exact null space the recovery wanders in (Walking: ``Bone.ry``
    swinging 1.3 rad, ``Body.ry`` and the feet turning back); held, no mesh is lost.
    """
    sk = rig.skeleton
    parents = sk.parents.tolist() if hasattr(sk.parents, "tolist") else list(sk.parents)
    n = len(sk.names)
    skins = torch.zeros(n, dtype=torch.bool)
    used = rig._weights.abs().sum(0) > 0 if hasattr(rig, "_weights") else torch.ones(len(rig._infl_nodes), dtype=bool)
    skins[rig._infl_nodes[used]] = True
    moves = skins.clone()  # the node or a descendant skins vertices
    changed = True  # glTF node order need not be topological: propagate to a fixed point
    while changed:
        changed = False
        for k, p in enumerate(parents):
            if p >= 0 and bool(moves[k]) and not bool(moves[p]):
                moves[p] = changed = True
    names = set(rig.param_names)
    out = []
    for j, name in enumerate(sk.names):
        own = [f"{name}.{c}" for c in _CHANNELS if f"{name}.{c}" in names]
        if not own or bool(skins[j]):
            continue
        children = [k for k, p in enumerate(parents) if p == j and bool(moves[k])]
        if all(all(f"{sk.names[k]}.{c}" in names for c in _CHANNELS) for k in children):
            out.extend(own)
    return out


def source_prior_targets(target_rig, source_rig, source_params: torch.Tensor, base: torch.Tensor, *,
                         relative: bool = False) -> torch.Tensor:
    """``(F, P)`` where the recovery's prior pulls each frame: the source's rotation of a joint both rigs
    name alike, turned into the target joint's axes (as the chooser reads it), on the target's rest
    value; ``base (P,)`` (the first frame's values) for every other parameter.

    The thesis's rig-space idea is that the target's curves look like the source's: among parameter
    sets that fit a frame (a root yaw undone by the body's), the prior then picks the one that moves
    as the source does, rather than the one that moves least. Translations and morph weights keep
    ``base``: two rigs' lengths need not share units (RobotExpressive's nodes carry a scale of 100).

    ``relative``: the source's motion since its frame 0 on top of ``base`` instead (``recovery.prior_to:
    motion``): per joint ``R_f = exp(m_f) exp(m_0)^T exp(b)``, composed as rotations (whole turns of the
    source's vectors are no motion) and unwrapped near ``base``, so the constant offset frame 0 was
    solved with is kept and only the motion away from it is pulled towards the source's.
    """
    sp = source_params.double()
    s_index = {n: i for i, n in enumerate(source_rig.param_names)}
    mapped = _in_target_axes(target_rig, source_rig, sp - source_rig.default_params().double(), s_index)
    rest = target_rig.default_params().double()
    out = base.double().expand(sp.shape[0], -1).clone()
    for k, n in enumerate(target_rig.param_names):
        if n in mapped and n.rsplit(".", 1)[-1] in ("rx", "ry", "rz") and not relative:
            out[:, k] = rest[k] + mapped[n]
    if relative:
        from ..core.rotations import axis_angle_to_matrix, matrix_to_axis_angle
        from .unwrap import rotation_triples, unwrap_rotations
        for cols in rotation_triples(target_rig).tolist():  # each FK rotation vector's three parameters
            names = [target_rig.param_names[c] if c >= 0 else None for c in cols]
            if not all(n in mapped for n in names):
                continue
            m = axis_angle_to_matrix(torch.stack([rest[c] + mapped[n] for c, n in zip(cols, names)], -1))
            b = axis_angle_to_matrix(base.double()[cols])
            out[:, cols] = matrix_to_axis_angle(m @ m[:1].transpose(-1, -2) @ b)
        out = unwrap_rotations(target_rig, out.to(target_rig.default_params().dtype), base).double()
    lo, hi = target_rig.lower.double(), target_rig.upper.double()
    return torch.maximum(torch.minimum(out, hi), lo)


def _world_rest_rotations(rig) -> Dict[str, torch.Tensor]:
    """Per skeleton node name, its bind-pose world orientation ``(3, 3)`` (scale removed)."""
    sk = rig.skeleton
    parents = sk.parents.tolist() if hasattr(sk.parents, "tolist") else list(sk.parents)
    world = []
    for k, p in enumerate(parents):
        r = sk.rest_rotation[k].double()
        world.append(r if p < 0 else world[p] @ r)
    out = {}
    for k, name in enumerate(sk.names):
        u, _, vt = torch.linalg.svd(world[k])
        out[name] = u @ vt
    return out


def _in_target_axes(target_rig, source_rig, delta: torch.Tensor, s_index: Dict[str, int]) -> Dict[str, torch.Tensor]:
    """``{target name: (F,) source motion about/along that target axis}`` for rotation and translation
    triples both rigs have (``J.rx/ry/rz``, ``J.tx/ty/tz``); ``delta`` is the source's motion from rest."""
    ws, wt = _world_rest_rotations(source_rig), _world_rest_rotations(target_rig)
    t_parent = dict(zip(target_rig.skeleton.names, _parent_names(target_rig)))
    s_parent = dict(zip(source_rig.skeleton.names, _parent_names(source_rig)))
    t_names = set(target_rig.param_names)
    out: Dict[str, torch.Tensor] = {}
    for joint in target_rig.skeleton.names:
        if joint not in ws:
            continue
        for kind, axes in (("r", ("rx", "ry", "rz")), ("t", ("tx", "ty", "tz"))):
            names = [f"{joint}.{a}" for a in axes]
            if not all(n in t_names and n in s_index for n in names):
                continue
            if kind == "r":
                a, b = ws[joint], wt[joint]
            else:  # translations live in the parent's frame
                ps, pt = s_parent.get(joint), t_parent.get(joint)
                a = ws[ps] if ps in ws else torch.eye(3, dtype=torch.float64)
                b = wt[pt] if pt in wt else torch.eye(3, dtype=torch.float64)
            v = delta[:, [s_index[n] for n in names]] @ (b.T @ a).T  # (F, 3) in the target's axes
            for c, n in enumerate(names):
                out[n] = v[:, c]
    return out


def _parent_names(rig) -> List[Optional[str]]:
    sk = rig.skeleton
    parents = sk.parents.tolist() if hasattr(sk.parents, "tolist") else list(sk.parents)
    return [sk.names[p] if p >= 0 else None for p in parents]
