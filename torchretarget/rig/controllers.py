"""Rig controllers and their YAML format.

A controller maps some rig parameters to joints (many to many, as in production rigs):

* ``fk``: a joint's rotation relative to its rest rotation, as a rotation vector (radians) with
  per-axis limits; ``axes`` picks the free components (``"x"`` for a hinge).
* ``translation``: a joint's translation offset from rest, in its parent's frame and units.
* ``scale``: a joint's local scale as a factor of its rest scale minus one (0 at rest, 0.1 = 10 %
  larger along that local axis), for files that animate scale.
* ``two_bone_ik``: a three-joint chain (root, middle, end) reaching for an effector; parameters are
  the effector's world offset from the end joint's rest position and, with ``pole: true``, the
  pole's world offset from its rest position (which sits in the chain's bend plane). The chain's
  root and middle joints are re-aimed after the other controllers have posed the skeleton.
* ``aggregate``: one value (radians) rotates several joints about one local axis, each with a gain
  (a hand's curl, a spine's bend).
* ``morph``: morph-target weights of a mesh node.

All parameters are zero at the rest (bind) pose except morph weights, which start at the mesh's
default weights.

A controllers YAML file::

    include_default: false      # true: start from the default rig (FK everywhere + root translation)
    controllers:
      - {type: translation, joint: Hips}
      - {type: scale, joint: UpperLeg.L, axes: y}
      - {type: fk, joint: Hips}
      - {type: fk, joint: LowerLeg.L, axes: x, limits_deg: [[-5, 150]]}
      - {type: two_bone_ik, name: arm_l, joints: [UpperArm.L, LowerArm.L, Hand.L], pole: true}
      - {type: aggregate, name: spine_bend, axis: [1, 0, 0], joints: {Abdomen: 1.0, Torso: 0.5}}
      - {type: morph, node: Head, targets: [Angry, Sad]}

Unknown keys, unknown joints and wrong values are refused with their dotted path
(``rig.yaml: controllers[2].joint: ...``).
"""
from __future__ import annotations

import math
import pathlib
from dataclasses import dataclass
from typing import Any, Dict, List, Literal, Optional, Sequence, Tuple

from ..config.schema import from_dict, option
from ..core.errors import ConfigError

AXES = "xyz"


@dataclass
class FKSpec:
    type: Literal["fk"] = option("fk", "rotation of one joint relative to its rest rotation")
    joint: str = option(doc="the joint (glTF node name)")
    name: Optional[str] = option(None, "controller name (default: the joint's name); parameters are NAME.rx/ry/rz")
    axes: str = option("xyz", "free rotation-vector components, a subset of 'xyz'")
    limits_deg: Optional[List[Tuple[float, float]]] = option(None, "[lower, upper] in degrees per free axis "
                                                                   "(default [-720, 720]: rolls pass 360)")


@dataclass
class TranslationSpec:
    type: Literal["translation"] = option("translation", "translation offset of a joint from its rest position")
    joint: str = option(doc="the joint (glTF node name)")
    name: Optional[str] = option(None, "controller name (default: JOINT.t); parameters are NAME.tx/ty/tz "
                                       "(JOINT.tx... by default)")
    axes: str = option("xyz", "free components, a subset of 'xyz'")
    limits: Optional[List[Tuple[float, float]]] = option(None, "[lower, upper] per free axis in the parent's units "
                                                               "(default unbounded)")


@dataclass
class ScaleSpec:
    type: Literal["scale"] = option("scale", "local scale of a joint relative to its rest scale")
    joint: str = option(doc="the joint (glTF node name)")
    name: Optional[str] = option(None, "controller name (default: JOINT.s); parameters are NAME.sx/sy/sz "
                                       "(JOINT.sx... by default)")
    axes: str = option("xyz", "free components, a subset of 'xyz'")
    limits: Optional[List[Tuple[float, float]]] = option(None, "[lower, upper] of scale / rest scale - 1 per free "
                                                               "axis (default [-0.99, inf))")


@dataclass
class IKSpec:
    type: Literal["two_bone_ik"] = option("two_bone_ik", "analytic two-bone IK with an effector and a pole")
    name: str = option(doc="controller name; parameters NAME.x/y/z (effector) and NAME.pole_x/y/z")
    joints: List[str] = option(doc="[root, middle, end] joints of the chain, each the parent of the next")
    pole: bool = option(True, "add pole-position parameters (else the pole stays at its rest position)")
    limits: Optional[Tuple[float, float]] = option(None, "[lower, upper] of every effector/pole offset component in "
                                                         "file units (default unbounded)")


@dataclass
class AggregateSpec:
    type: Literal["aggregate"] = option("aggregate", "one value rotating several joints")
    name: str = option(doc="controller and parameter name")
    axis: Tuple[float, float, float] = option((1.0, 0.0, 0.0), "rotation axis in each joint's local rest frame")
    joints: Dict[str, float] = option(doc="joint -> gain (radians of rotation per unit of the value)")
    limits_deg: Tuple[float, float] = option((-180.0, 180.0), "[lower, upper] of the value, in degrees")
    default: float = option(0.0, "default value in degrees")


@dataclass
class MorphSpec:
    type: Literal["morph"] = option("morph", "morph-target weights of a mesh node")
    node: str = option(doc="the mesh node (glTF node name)")
    targets: Optional[List[str]] = option(None, "target names (default: all); parameters NODE.morph.TARGET")
    limits: Tuple[float, float] = option((0.0, 1.0), "[lower, upper] of each weight")


SPECS = {"fk": FKSpec, "translation": TranslationSpec, "scale": ScaleSpec, "two_bone_ik": IKSpec,
         "aggregate": AggregateSpec, "morph": MorphSpec}


@dataclass
class RigFile:
    include_default: bool = option(False, "start from the default rig (FK for every joint, root translation, morphs)")
    controllers: List[Any] = option([], "the controllers, in order")


def parse_controllers(data: Any, source: str, joints: Sequence[str], mesh_targets: Dict[str, List[str]],
                      parents: Dict[str, Optional[str]]) -> Tuple[bool, list]:
    """Validate controllers data (as loaded from YAML) against a skeleton.

    Args:
        data: the YAML document.
        source: the file name used in messages.
        joints: joint names of the skeleton.
        mesh_targets: mesh node name -> its morph target names.
        parents: joint name -> parent joint name (None for roots).

    Returns:
        ``(include_default, specs)``.

    Raises:
        ConfigError: unknown keys, types, joints, targets, or malformed chains, with dotted paths.
    """
    if data is None:
        data = {}
    if isinstance(data, list):
        data = {"controllers": data}
    try:
        top = from_dict(RigFile, data, "")
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    specs, names = [], set()
    joint_set = set(joints)

    def need_joint(name: str, where: str) -> None:
        if name not in joint_set:
            near = [j for j in joints if j.lower().startswith(name.lower()[:3])][:5]
            hint = f" (similar: {', '.join(near)})" if near else ""
            raise ConfigError(f"{source}: {where}: no joint named {name!r} in the skeleton{hint}; "
                              f"it has {len(joints)} joints: {', '.join(joints[:12])}"
                              f"{'...' if len(joints) > 12 else ''}")

    for i, item in enumerate(top.controllers):
        where = f"controllers[{i}]"
        if not isinstance(item, dict):
            raise ConfigError(f"{source}: {where}: expected a mapping with a 'type', got {item!r}")
        kind = item.get("type")
        if kind not in SPECS:
            raise ConfigError(f"{source}: {where}.type: expected one of {', '.join(map(repr, SPECS))}, got {kind!r}")
        try:
            spec = from_dict(SPECS[kind], item, where)
        except ConfigError as exc:
            raise ConfigError(f"{source}: {exc}") from None
        if kind in ("fk", "translation", "scale"):
            need_joint(spec.joint, f"{where}.joint")
            if not spec.axes or any(a not in AXES for a in spec.axes) or len(set(spec.axes)) != len(spec.axes):
                raise ConfigError(f"{source}: {where}.axes: expected a subset of 'xyz', got {spec.axes!r}")
            lim = spec.limits_deg if kind == "fk" else spec.limits
            key = "limits_deg" if kind == "fk" else "limits"
            if lim is not None:
                if len(lim) != len(spec.axes):
                    raise ConfigError(f"{source}: {where}.{key}: expected {len(spec.axes)} [lower, upper] pairs "
                                      f"(one per axis of {spec.axes!r}), got {len(lim)}")
                for k, (lo, hi) in enumerate(lim):
                    if not lo < hi:
                        raise ConfigError(f"{source}: {where}.{key}[{k}]: expected lower < upper, got [{lo}, {hi}]")
                    if lo > 0 or hi < 0:
                        raise ConfigError(f"{source}: {where}.{key}[{k}]: the range must contain 0 (the rest "
                                          f"pose), got [{lo}, {hi}]")
        elif kind == "two_bone_ik":
            if len(spec.joints) != 3:
                raise ConfigError(f"{source}: {where}.joints: expected [root, middle, end], got {spec.joints}")
            for k, j in enumerate(spec.joints):
                need_joint(j, f"{where}.joints[{k}]")
            for k in (1, 2):
                if parents.get(spec.joints[k]) != spec.joints[k - 1]:
                    raise ConfigError(f"{source}: {where}.joints[{k}]: {spec.joints[k]!r} is not a child of "
                                      f"{spec.joints[k - 1]!r} (its parent is {parents.get(spec.joints[k])!r})")
            if spec.limits is not None and not spec.limits[0] < 0 < spec.limits[1]:
                raise ConfigError(f"{source}: {where}.limits: expected lower < 0 < upper, got {list(spec.limits)}")
        elif kind == "aggregate":
            if not spec.joints:
                raise ConfigError(f"{source}: {where}.joints: expected at least one joint")
            for j in spec.joints:
                need_joint(j, f"{where}.joints.{j}")
            if math.sqrt(sum(a * a for a in spec.axis)) < 1e-9:
                raise ConfigError(f"{source}: {where}.axis: expected a non-zero axis, got {list(spec.axis)}")
            lo, hi = spec.limits_deg
            if not lo <= spec.default <= hi or not lo < hi:
                raise ConfigError(f"{source}: {where}.limits_deg: expected lower <= default ({spec.default}) <= upper, "
                                  f"got [{lo}, {hi}]")
        elif kind == "morph":
            if spec.node not in mesh_targets:
                raise ConfigError(f"{source}: {where}.node: no mesh node with morph targets named {spec.node!r}; "
                                  f"candidates: {', '.join(mesh_targets) or 'none'}")
            for t in spec.targets or []:
                if t not in mesh_targets[spec.node]:
                    raise ConfigError(f"{source}: {where}.targets: {spec.node!r} has no morph target {t!r}; it has "
                                      f"{', '.join(mesh_targets[spec.node])}")
            if not spec.limits[0] < spec.limits[1]:
                raise ConfigError(f"{source}: {where}.limits: expected lower < upper, got {list(spec.limits)}")
        cname = controller_name(spec)
        if cname in names:
            raise ConfigError(f"{source}: {where}: a controller named {cname!r} already exists; give it another name")
        names.add(cname)
        specs.append(spec)
    return top.include_default, specs


def controller_name(spec) -> str:
    if isinstance(spec, FKSpec):
        return spec.name or spec.joint
    if isinstance(spec, TranslationSpec):
        return spec.name or f"{spec.joint}.t"
    if isinstance(spec, ScaleSpec):
        return spec.name or f"{spec.joint}.s"
    if isinstance(spec, MorphSpec):
        return f"{spec.node}.morph"
    return spec.name


def default_specs(joints: Sequence[str], roots: Sequence[str], mesh_targets: Dict[str, List[str]],
                  translated: Sequence[str] = (), scaled: Sequence[str] = (), rotated: Sequence[str] = ()) -> list:
    """The default rig: translation of each root joint, FK of every joint, then what the file's
    animations drive beyond that (FK of ``rotated`` non-joint nodes, translation of ``translated``
    non-root joints, scale of ``scaled`` joints), morph weights of every mesh."""
    specs: list = [TranslationSpec(joint=r) for r in roots]
    specs += [FKSpec(joint=j) for j in joints]
    specs += [FKSpec(joint=n) for n in rotated if n not in set(joints)]
    specs += [TranslationSpec(joint=n) for n in translated if n not in set(roots)]
    specs += [ScaleSpec(joint=n) for n in scaled]
    specs += [MorphSpec(node=n) for n, t in mesh_targets.items() if t]
    return specs


def merge_specs(base: list, extra: list) -> list:
    """``base`` with ``extra`` added; an extra controller with the same name replaces the base one."""
    out = list(base)
    index = {controller_name(s): k for k, s in enumerate(out)}
    for s in extra:
        k = index.get(controller_name(s))
        if k is None:
            index[controller_name(s)] = len(out)
            out.append(s)
        else:
            out[k] = s
    return out


def read_controllers_file(path) -> Any:
    from ..config.loader import read_yaml
    return read_yaml(pathlib.Path(path))
