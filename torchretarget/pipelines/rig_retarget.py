"""Rig-space motion retargeting (thesis chapter 3, figure 3.2): a source animation onto a target rig.

Stages, each callable on its own (issue 6's refinement reruns parts of them):

1. :func:`load_source_animation`: the source's rest mesh and poses ``(F, Vs, 3)`` from a rigged glTF
   (its animation evaluated exactly, every channel) or a mesh sequence;
2. ``shared_joint_markers`` (``torchretarget.transfer``): marker pairs from the joints two skeletons
   name alike (when no markers are given);
3. ``first_frame_params`` (``torchretarget.recover``): the target's first-frame parameters ``(P,)``
   from the rig's defaults and ``{name: value}`` overrides;
4. :func:`build_transfer`: the correspondence and the factored deformation transfer (E1..E5) from
   the source's rest mesh to the target's; its ``transfer.transfer(poses, initial=...)`` gives the
   desired meshes ``(F, V, 3)``, frame 0 pulled by E5 towards the target's first-frame mesh;
5. :func:`recover_rig_params` (``torchretarget.recover``): the rig parameters ``(F, P)`` whose meshes
   match the desired meshes, frame 0 held at the first-frame parameters;
6. :func:`retarget_metrics` and ``edge_length_distortion`` (``torchretarget.transfer``): fidelity, bone
   lengths, jitter, stretch.

:func:`retarget_rig` chains them; :func:`run` (``task: rig_retarget``) is a thin layer over it that
reads the config and writes ``rig_params.json``, ``transfer.npz``, ``retargeted.glb``,
``metrics.json``, ``param_curves.png`` and ``side_by_side.gif``.

Convention: vertices in the files' units, right-handed, y up; poses ``(F, V, 3)`` batch first; faces
``(T, 3)`` int64; markers ``(M, 2)`` int64 (source vertex, target vertex), 0-based, in the rigs' vertex
order (mesh nodes in node order, primitives in order, nothing welded).
"""
from __future__ import annotations

import dataclasses
import logging
import math
import pathlib
import re
import time
from typing import Dict, List, NamedTuple, Optional, Union

import torch

from ..config.rig_recovery import RecoveryOptions
from ..config.rig_retarget import (RetargetRecoveryOptions, RRDesiredSection, RRFirstFrameSection, RRMarkersSection,
                                   RRSourceSection, TransferOptions)
from ..core.checks import as_tensor, check_finite, check_shape
from ..core.errors import InputError, warn
# the first-frame solve under another name: retarget_rig takes a flag named solve_first_frame
from ..recover import first_frame_params, recover_rig_params
from ..recover import settle_first_frame as _settle_first
from ..recover import solve_first_frame as _solve_first
from ..rig import Rig, load_rig
from ..transfer import DeformationTransfer, TransferWeights, correspond, load_markers, validate_markers
from ..transfer.deformation_transfer import edge_length_distortion, jitter, temporal_weight
from ..transfer.markers import bind_pose, shared_joint_markers

PathLike = Union[str, pathlib.Path]
# the API's defaults are the config's (one definition; tests/config/test_options.py compares them)
_SOURCE, _FIRST, _MARKERS, _DESIRED = RRSourceSection(), RRFirstFrameSection(), RRMarkersSection(), RRDesiredSection()
_GLTF_SUFFIXES = (".glb", ".gltf")


class SourceAnimation(NamedTuple):
    """The source character's rest mesh and animation.

    Attributes:
        reference: ``(Vs, 3)`` rest mesh (the glTF's bind pose, or the sequence's reference).
        poses: ``(F, Vs, 3)`` the animation's meshes.
        faces: ``(Ts, 3)`` int64.
        rig: the source :class:`~torchretarget.rig.Rig` (None for a mesh sequence).
        frames: indices of the frames used in the full animation.
        joints: ``(F, J, 3)`` the source rig's joint positions per frame (None for a mesh sequence).
        animation: the glTF animation used (None for a mesh sequence).
        fps: its sampling rate.
    """

    reference: torch.Tensor
    poses: torch.Tensor
    faces: torch.Tensor
    rig: Optional[Rig]
    frames: List[int]
    joints: Optional[torch.Tensor] = None
    animation: Union[None, int, str] = None
    fps: float = 30.0


class RigRetargetResult(NamedTuple):
    """What :func:`retarget_rig` returns.

    Attributes:
        params: ``(F, P)`` the target's rig parameters per frame (frame 0: the first-frame parameters).
        names: ``P`` parameter names.
        desired: ``(F, V, 3)`` deformation-transfer meshes (what the rig was asked to reproduce).
        recovered: ``(F, V, 3)`` the rig's meshes for ``params``.
        faces: ``(T, 3)`` int64, the target's triangles.
        metrics: transfer and recovery figures (see :func:`retarget_metrics`).
        source: ``(F, Vs, 3)`` the source poses used.
        source_faces: ``(Ts, 3)`` int64.
        joints: ``(F, J, 3)`` the target's joint positions for ``params``.
        markers: ``(M, 2)`` the marker pairs used.
        solved: names of the parameters solved after the first frame.
        source_joints: ``(F, Js, 3)`` the source rig's joints (None for a mesh sequence).
    """

    params: torch.Tensor
    names: List[str]
    desired: torch.Tensor
    recovered: torch.Tensor
    faces: torch.Tensor
    metrics: dict
    source: torch.Tensor
    source_faces: torch.Tensor
    joints: torch.Tensor
    markers: torch.Tensor
    solved: Optional[List[str]] = None
    source_joints: Optional[torch.Tensor] = None


# ---------------------------------------------------------------------------------------------- stages

def _as_rig(model, controllers=None, what: str = "target") -> Rig:
    if isinstance(model, Rig):
        if controllers is not None:
            raise InputError(f"{what}_controllers: give them to load_rig, not with an already built Rig")
        return model
    if isinstance(model, (str, pathlib.Path)):
        return load_rig(model, controllers)
    raise InputError(f"{what}: expected a rigged glTF path or a Rig, got {type(model).__name__}")


def _is_gltf(spec) -> bool:
    return isinstance(spec, (str, pathlib.Path)) and pathlib.Path(spec).suffix.lower() in _GLTF_SUFFIXES


def load_source_animation(source, animation: Union[None, int, str] = None, fps: float = 30.0, *,
                          reference=None, start: int = 0, stop: Optional[int] = None, step: int = 1
                          ) -> SourceAnimation:
    """The source's rest mesh and animation.

    Args:
        source: a rigged ``.glb``/``.gltf`` path or a :class:`~torchretarget.rig.Rig` (its animation is
            evaluated exactly through the glTF's channels, morph weights included: the default rig's
            parameters cannot carry every channel, e.g. RobotExpressive's Body translation); or a mesh
            sequence (a folder, glob or list of OBJ/PLY/OFF files, as
            :func:`torchretarget.io.mesh.load_mesh_sequence` reads them); or a tuple
            ``(reference (Vs, 3), poses (F, Vs, 3), faces (Ts, 3))``.
        animation: glTF animation name or index (None: the first).
        fps: glTF sampling rate.
        reference: rest mesh of a mesh sequence (a path, or ``(Vs, 3)``); None: the first pose.
        start, stop, step: frames used (a slice of the animation).

    Returns:
        :class:`SourceAnimation`.

    Raises:
        InputError: missing/unreadable files, no such animation, a reference whose vertex count or
            faces differ from the sequence's, a selection with no frame.
    """
    from ..io.mesh import load_mesh, load_mesh_sequence

    if not (isinstance(step, int) and step >= 1 and isinstance(start, int) and start >= 0):
        raise InputError(f"start, step: expected integers start >= 0 and step >= 1, got {start!r}, {step!r}")
    sel = slice(start, stop, step)
    rig, joints = None, None
    if isinstance(source, Rig) or _is_gltf(source):
        if reference is not None:
            raise InputError("reference: only for mesh sequences (a glTF's rest mesh is its bind pose)")
        rig = _as_rig(source, what="source")
        with torch.no_grad():
            exact, pose = rig.pose_from_animation(animation, fps=fps)
            ref = rig.forward(rig.default_params()).vertices[0]
        n = len(pose.times)
        poses, faces, joints = exact.vertices, rig.faces, exact.joints
    elif isinstance(source, tuple) and len(source) == 3:
        ref = as_tensor(source[0], "source[0] (reference)")
        poses = as_tensor(source[1], "source[1] (poses)")
        faces = as_tensor(source[2], "source[2] (faces)", dtype=torch.int64)
        check_shape(ref, "source[0] (reference)", ("V", 3))
        check_shape(poses, "source[1] (poses)", ("F", ref.shape[0], 3))
        n = poses.shape[0]
    else:
        poses, faces = load_mesh_sequence(source)
        n = poses.shape[0]
        if reference is None:
            ref = poses[0]
        elif isinstance(reference, (str, pathlib.Path)):
            ref, ref_faces = load_mesh(reference)
            if ref.shape[0] != poses.shape[1] or not torch.equal(ref_faces, faces):
                raise InputError(f"{reference}: expected the mesh sequence's {poses.shape[1]} vertices and faces, "
                                 f"got {ref.shape[0]} vertices" + ("" if ref.shape[0] != poses.shape[1]
                                                                   else " with other faces"))
        else:
            ref = as_tensor(reference, "reference")
            check_shape(ref, "reference", (poses.shape[1], 3))
    frames = list(range(n))[sel]
    if not frames:
        raise InputError(f"source: start={start}, stop={stop}, step={step} select no frame out of {n}")
    check_finite(poses, "source poses")
    return SourceAnimation(ref.double(), poses[frames].double(), faces.long(), rig, frames,
                           None if joints is None else joints[frames].double(), animation, fps)


def triangle_joints(rig: Rig) -> List[str]:
    """Per triangle, the name of the joint that moves it most (its vertices' summed skin weights)."""
    w = rig._weights.double()  # (V, G) skin weights per influence
    names = [rig.skeleton.names[int(n)] for n in rig._infl_nodes.tolist()]
    tri = w[rig.faces].sum(1).argmax(-1)  # (T,)
    return [names[int(g)] for g in tri.tolist()]


def _neighbour_names(rig: Rig) -> Dict[str, set]:
    """Per joint name, itself, its parent and its children (by skeleton node)."""
    sk = rig.skeleton
    out = {n: {n} for n in sk.names}
    for k, p in enumerate(sk.parents.tolist()):
        if p >= 0:
            out[sk.names[k]].add(sk.names[p])
            out[sk.names[p]].add(sk.names[k])
    return out


def joint_consistent_pairs(correspondence, source_rig: Rig, target_rig: Rig):
    """The correspondence less the pairs whose triangles two rigs skin to unrelated joints.

    Closest-point correspondence pairs whatever lies close once the source is deformed onto the
    target; where limbs differ in proportion (a robot's fists and thin upper arms against a woman's
    forearms) a target limb's triangles pair with triangles of the joint next to it, which turn
    differently, and the transferred limb stretches (Running: a leg to twice its length). Two rigs
    that name joints alike say which triangles belong together: a pair is kept when the joint that
    moves the target triangle most has the source triangle's joint's name, or its parent's or a
    child's (a source joint the target lacks counts as its nearest ancestor the target has). The target
    triangles left without a pair become orphans (E2: they follow their
    neighbours). Returns a new :class:`~torchretarget.transfer.Correspondence` and the count dropped.
    """
    import dataclasses as _dc
    t_names = triangle_joints(target_rig)
    t_set = set(target_rig.skeleton.names)
    # a source joint the target lacks (a robot's finger) counts as its nearest ancestor the target has
    lift = {n: source_rig.skeleton.nearest_in(n, t_set) or n for n in set(source_rig.skeleton.names)}
    s_names = [lift[n] for n in triangle_joints(source_rig)]
    near = _neighbour_names(target_rig)
    pairs = correspondence.pairs
    pl = pairs.tolist()
    exact = torch.tensor([s_names[s] == t_names[t] for s, t in pl], dtype=torch.bool)
    has_exact = torch.zeros(correspondence.n_target_triangles, dtype=torch.bool)
    has_exact[pairs[exact][:, 1]] = True
    # a neighbouring joint's triangle only where the target triangle has no partner of its own joint:
    # partners on two rigid segments that turn apart (an elbow) would pull the triangle both ways
    near_ok = torch.tensor([t_names[t] in near and s_names[s] in near[t_names[t]] for s, t in pl], dtype=torch.bool)
    keep = exact | (near_ok & ~has_exact[pairs[:, 1]])
    kept = pairs[keep]
    matched = torch.zeros(correspondence.n_target_triangles, dtype=torch.bool)
    matched[kept[:, 1]] = True
    matched_s = torch.zeros(correspondence.n_source_triangles, dtype=torch.bool)
    matched_s[kept[:, 0]] = True
    new = _dc.replace(correspondence, pairs=kept, orphans=torch.nonzero(~matched).flatten(),
                      unmatched_source=torch.nonzero(~matched_s).flatten())
    return new, int((~keep).sum())


class MotionTransfer(NamedTuple):
    """What :func:`build_transfer` returns: the solver (``transfer.transfer(poses, initial=...)`` gives
    desired meshes; reusable for more frames and for refinement), the correspondence and timings."""

    transfer: DeformationTransfer
    correspondence: object
    seconds: dict


def build_transfer(source_reference, source_faces, target_reference, target_faces, markers,
                   options: Optional[TransferOptions] = None, *, marker_source: Optional[str] = None,
                   progress: bool = False, rigs: Optional[tuple] = None) -> MotionTransfer:
    """The correspondence and the factored deformation transfer (eq. 3.3) from source to target rest meshes.

    Args:
        source_reference: ``(Vs, 3)``. source_faces: ``(Ts, 3)`` int64.
        target_reference: ``(Vt, 3)`` the target's rest mesh. target_faces: ``(Tt, 3)`` int64.
        markers: ``(M, 2)`` (source vertex, target vertex).
        options: :class:`~torchretarget.config.rig_retarget.TransferOptions` (the config's ``weights``,
            ``correspondence`` and ``solve`` sections; ``weights.w5`` None: 1, an animation; None: defaults).
        marker_source: where the markers came from, for messages.
        progress: progress bars.
        rigs: ``(source_rig, target_rig)`` whose skeletons name joints alike: the pairs are filtered
            by :func:`joint_consistent_pairs` (None: closest-point pairs as they are).

    Raises:
        InputError: markers out of range or too few, bad weights, bad meshes (see ``correspond``).
    """
    o = TransferOptions() if options is None else options
    w = o.weights
    weights = TransferWeights(w.w1, w.w2, w.w3, w.w4, temporal_weight(w.w5, True))  # an animation
    weights.check()
    weld_tolerance, proximity = o.solve.weld_tolerance, o.solve.proximity
    correspondence_options = dataclasses.asdict(o.correspondence)
    t0 = time.perf_counter()
    corr = correspond(source_reference, source_faces, target_reference, target_faces, markers,
                      weld_tolerance=weld_tolerance, marker_source=marker_source, progress=progress,
                      **(correspondence_options or {}))
    dropped = 0
    if rigs is not None:
        corr, dropped = joint_consistent_pairs(corr, *rigs)
    t1 = time.perf_counter()
    dt = DeformationTransfer(source_reference, source_faces, target_reference, target_faces, corr, weights,
                             weld_tolerance=weld_tolerance, proximity=proximity)
    dt.stats["pairs_dropped_by_joint"] = dropped
    return MotionTransfer(dt, corr, {"correspondence": t1 - t0, "factor_setup": time.perf_counter() - t1})


def retarget_metrics(rig, params: torch.Tensor, desired: torch.Tensor, recovered: torch.Tensor,
                     joints: torch.Tensor, reference_joints: Optional[torch.Tensor] = None) -> dict:
    """Fidelity of the recovered rig to the desired meshes, bone lengths and jitter.

    Args:
        rig: the target rig (for its diagonal, bones and parameter scales).
        params: ``(F, P)``. desired, recovered: ``(F, V, 3)``. joints: ``(F, J, 3)``.
        reference_joints: ``(J, 3)`` whose bone lengths should hold (default: frame 0's).

    Returns:
        ``vertex_error`` (``|recovered - desired|`` over the bind pose's bounding-box diagonal: max,
        mean, 99th percentile, per frame), ``bone_length_error`` (``|l_f - l_ref| / l_ref``),
        ``param_jitter`` (second differences over time, in the parameters' scale units) and
        ``desired_jitter`` (the desired meshes' second differences over the diagonal).
    """
    diag = float(rig.diagonal)
    err = (recovered.double() - desired.double()).norm(dim=-1) / diag
    ref = joints[0] if reference_joints is None else reference_joints
    bone = {}
    pairs = rig.bone_pairs
    if len(pairs):
        l0 = (ref[pairs[:, 1]] - ref[pairs[:, 0]]).norm(dim=-1).double()
        lf = (joints[:, pairs[:, 1]] - joints[:, pairs[:, 0]]).norm(dim=-1).double()
        keep = l0 > 1e-9 * diag  # zero-length bones have no length to keep
        rel = (lf[:, keep] - l0[keep]).abs() / l0[keep]
        bone = {"max_relative": float(rel.max()) if rel.numel() else 0.0,
                "mean_relative": float(rel.mean()) if rel.numel() else 0.0, "bones": int(keep.sum())}
    out = {"diagonal": diag,
           "vertex_error": {"max_relative": float(err.max()), "mean_relative": float(err.mean()),
                            "p99_relative": float(torch.quantile(err.flatten()[:1_000_000].float(), 0.99)),
                            "per_frame_max_relative": err.max(-1).values.tolist(),
                            "per_frame_mean_relative": err.mean(-1).tolist()},
           "bone_length_error": bone,
           "desired_jitter_relative": jitter(desired) / diag,
           "recovered_jitter_relative": jitter(recovered) / diag}
    if params.shape[0] >= 3:
        acc = (params[2:] - 2 * params[1:-1] + params[:-2]).abs().double() / rig.param_scale.double()
        out["param_jitter"] = {"mean_second_difference": float(acc.mean()), "max_second_difference": float(acc.max()),
                               "unit": "parameter scale units (radians, weights; lengths in 1 % of the diagonal) "
                                       "per frame^2"}
    return out


_FOOT = re.compile(r"foot|toe|ankle", re.I)
_THIGH = re.compile(r"upper_?leg|up_?leg|thigh", re.I)


def _side(name: str) -> str:
    m = re.search(r"(\.|_|\b)(l|r|left|right)$", name, re.I) or re.search(r"^(left|right)", name, re.I)
    return (m.group(m.lastindex) if m else "")[:1].lower()


def leg_length(rig: Rig, foot: str) -> float:
    """Bind-pose distance from a foot joint to the thigh joint of its side (``UpperLeg.L``, ``LeftUpLeg``,
    ``thigh_r``...); without one, 0.45 of the bind mesh's height (a humanoid's leg)."""
    _, joints = bind_pose(rig)
    names = rig.joint_names
    k = names.index(foot)
    thighs = [i for i, n in enumerate(names) if _THIGH.search(n) and _side(n) == _side(foot)]
    if thighs:
        return float((joints[thighs[0]] - joints[k]).norm())
    v, _ = bind_pose(rig)
    return 0.45 * float(v[:, 1].max() - v[:, 1].min())


def foot_skate(source_joints: torch.Tensor, target_joints: torch.Tensor, source_rig: Rig, target_rig: Rig, *,
               height: float = 0.05, speed: float = 0.05) -> dict:
    """Horizontal travel of planted feet per frame, source and target, in percent of leg length.

    A source foot (a joint both rigs name alike, matching foot/toe/ankle) is planted between
    frames ``f`` and ``f + 1`` when it is within ``height`` leg lengths of its lowest height (y up)
    in both and moves less than ``speed`` leg lengths horizontally (x, z). Over those frame pairs,
    ``source`` is the source foot's mean horizontal travel per frame and ``target`` the target
    foot's (the same joint name), each over its own leg length: where the source's foot stays put,
    the target's should too.

    Args:
        source_joints: ``(F, Js, 3)``. target_joints: ``(F, Jt, 3)``. source_rig, target_rig: for
            names and leg lengths.

    Returns:
        ``{"source": %, "target": %, "planted_frames": n, "feet": {name: {...}}}``; the figures are
        None when no shared foot is planted.
    """
    feet = [n for n in target_rig.joint_names if _FOOT.search(n) and n in set(source_rig.joint_names)]
    out, tot_s, tot_t, tot_n = {}, 0.0, 0.0, 0
    for name in feet:
        s = source_joints[:, source_rig.joint_names.index(name)].double()
        t = target_joints[:, target_rig.joint_names.index(name)].double()
        ls, lt = leg_length(source_rig, name), leg_length(target_rig, name)
        low = (s[:, 1] - s[:, 1].min()) <= height * ls
        step_s = (s[1:, [0, 2]] - s[:-1, [0, 2]]).norm(dim=-1)
        step_t = (t[1:, [0, 2]] - t[:-1, [0, 2]]).norm(dim=-1)
        planted = low[1:] & low[:-1] & (step_s <= speed * ls)
        n = int(planted.sum())
        if n == 0:
            continue
        fs, ft = float(step_s[planted].sum() / ls * 100), float(step_t[planted].sum() / lt * 100)
        out[name] = {"source": fs / n, "target": ft / n, "planted_frames": n, "leg_length_source": ls,
                     "leg_length_target": lt}
        tot_s, tot_t, tot_n = tot_s + fs, tot_t + ft, tot_n + n
    return {"source": tot_s / tot_n if tot_n else None, "target": tot_t / tot_n if tot_n else None,
            "planted_frames": tot_n, "unit": "percent of leg length per frame", "feet": out}


def parameter_ranges(source_params: torch.Tensor, source_rig: Rig, params: torch.Tensor, target_rig: Rig) -> dict:
    """Per parameter both rigs name alike: the source's and the recovered span over the clip (scale units:
    radians for rotations), and the worst excess of a recovered rotation's span over its source's.

    The source's spans are measured about the target joint's axes (the source's rotation vectors turned
    by the two bind frames, as the chooser reads them): two rigs' joints of one name need not share local
    axes (RobotExpressive's forearms and Casual Female's), so ``LowerArm.R.rx`` of one is not the other's.
    ``worst_rotation_excess_raw`` compares the names' own axes instead."""
    from ..recover.chooser import choose_parameters
    s_index = {n: i for i, n in enumerate(source_rig.param_names)}
    mapped = choose_parameters(target_rig, source_rig, source_params).source_span
    per, worst, worst_name, raw, raw_name = {}, -math.inf, None, -math.inf, None
    units = list(getattr(target_rig, "param_units", []))
    for k, n in enumerate(target_rig.param_names):
        i = s_index.get(n)
        if i is None:
            continue
        a_raw = float((source_params[:, i].max() - source_params[:, i].min()) / source_rig.param_scale[i])
        a = mapped.get(n, a_raw)
        b = float((params[:, k].max() - params[:, k].min()) / target_rig.param_scale[k])
        per[n] = [a, b, a_raw]
        if not units or units[k] == "rad":
            if b - a > worst:
                worst, worst_name = b - a, n
            if b - a_raw > raw:
                raw, raw_name = b - a_raw, n
    return {"worst_rotation_excess": worst if worst_name else None, "worst_rotation_parameter": worst_name,
            "worst_rotation_excess_raw": raw if raw_name else None, "worst_rotation_parameter_raw": raw_name,
            "spans": per, "unit": "parameter scale units: [source span about the target's axes, recovered span, "
                                  "source span about its own axes]"}


def loop_closure(params: torch.Tensor, scale: torch.Tensor) -> float:
    """Largest difference between the first and the last frame's parameters, in scale units."""
    return float(((params[-1] - params[0]).abs().double() / scale.double()).max()) if params.shape[0] > 1 else 0.0


def is_loop(poses: torch.Tensor, tolerance: float = 0.01) -> bool:
    """The clip's last pose is its first (within ``tolerance`` of the bounding-box diagonal)."""
    ref = poses[0].double()
    diag = float((ref.max(0).values - ref.min(0).values).norm()) or 1.0
    return poses.shape[0] > 2 and float((poses[-1].double() - ref).norm(dim=-1).max()) <= tolerance * diag


# the keywords of version 0.1 that the option types replace: name -> (options, field)
_DEPRECATED = {**{k: ("transfer", "weights", k) for k in ("w1", "w2", "w3", "w4", "w5", "two_sided")},
               "weld_tolerance": ("transfer", "solve", "weld_tolerance"),
               "proximity": ("transfer", "solve", "proximity"),
               "correspondence_options": ("transfer", "correspondence", None),
               "recovery_options": ("recovery", None, None),
               **{k: ("recovery", None, k) for k in ("wu", "ws", "solve", "mode", "max_iter", "parameters", "prior",
                                                     "prior_to", "hold", "hold_redundant", "periodic", "unwrap")}}


def _replace(options, fields: dict, what: str):
    """``dataclasses.replace`` that names an unknown field (a TypeError, as for an unknown keyword)."""
    known = {f.name for f in dataclasses.fields(options)}
    unknown = sorted(set(fields) - known)
    if unknown:
        raise TypeError(f"{what}: unknown option(s) {unknown}; expected some of {sorted(known)}")
    return dataclasses.replace(options, **fields)


def api_options(transfer: Optional[TransferOptions], recovery, deprecated: dict, caller: str = "retarget_rig",
                stacklevel: int = 3) -> tuple:
    """``(TransferOptions, RetargetRecoveryOptions)`` of :func:`retarget_rig`: the given ones (None: the
    defaults; a plain :class:`~torchretarget.config.rig_recovery.RecoveryOptions` completed with the
    defaults of the other fields), with the deprecated keywords of version 0.1 applied on top of them.

    Raises:
        TypeError: a keyword that is neither an argument nor a deprecated one, options of another type.
    """
    topt = TransferOptions() if transfer is None else transfer
    if not isinstance(topt, TransferOptions):
        raise TypeError(f"{caller}: transfer: expected TransferOptions, got {type(topt).__name__}")
    if recovery is None:
        rc = RetargetRecoveryOptions()
    elif isinstance(recovery, RetargetRecoveryOptions):
        rc = recovery
    elif isinstance(recovery, RecoveryOptions):
        rc = RetargetRecoveryOptions(**{f.name: getattr(recovery, f.name) for f in dataclasses.fields(recovery)})
    else:
        raise TypeError(f"{caller}: recovery: expected RetargetRecoveryOptions or RecoveryOptions, got "
                        f"{type(recovery).__name__}")
    unknown = sorted(set(deprecated) - set(_DEPRECATED))
    if unknown:
        raise TypeError(f"{caller}() got an unexpected keyword argument {unknown[0]!r}")
    if deprecated:
        import warnings
        warnings.warn(f"{caller}: the keywords {sorted(deprecated)} are deprecated and will be removed in the next "
                      "release; pass transfer=TransferOptions(...) and recovery=RetargetRecoveryOptions(...)",
                      DeprecationWarning, stacklevel=stacklevel)
    sections = {"weights": {}, "solve": {}, "correspondence": {}}
    rec = {}
    for key, value in deprecated.items():
        group, section, field = _DEPRECATED[key]
        if key == "correspondence_options":
            sections["correspondence"].update(value or {})
        elif key == "recovery_options":
            rec.update(value or {})
        elif group == "transfer":
            sections[section][field] = value
        else:
            if field == "solve":  # the API's None (every parameter) is the config's []
                value = [] if value is None else [value] if isinstance(value, str) else list(value)
            rec[field] = value
    topt = TransferOptions(**{name: _replace(getattr(topt, name), fields, f"{caller}: transfer.{name}")
                              for name, fields in sections.items()})
    return topt, _replace(rc, rec, f"{caller}: recovery")


def _stretch(reference, poses, faces) -> dict:
    """Edge stretch over the whole mesh (the rigs' meshes are several components)."""
    return edge_length_distortion(reference, poses, faces, per_component=False)


# ---------------------------------------------------------------------------------------------- the API

def retarget_rig(source, target, markers=None, first_params=None, *, fps: float = _SOURCE.fps,
                 animation: Union[None, int, str] = None, source_reference=None, start: int = _SOURCE.start,
                 stop: Optional[int] = None, step: int = _SOURCE.step, target_controllers=None,
                 solve_first_frame: bool = _FIRST.solve, marker_directions: bool = _MARKERS.directions,
                 transfer: Optional[TransferOptions] = None, recovery: Optional[RetargetRecoveryOptions] = None,
                 skin_blend: bool = _DESIRED.skin_blend, joint_pairs: bool = True, settle_first_frame: bool = True,
                 skin_smooth: int = 0, skin_pull_joints: Optional[Dict[str, float]] = None,
                 skin_pull_stretch: Optional[float] = _DESIRED.skin_pull_stretch,
                 skin_pull_scaled: Optional[List[str]] = None,
                 threads: Optional[int] = 1, log: Optional[logging.Logger] = None,
                 progress: bool = False, **deprecated) -> RigRetargetResult:
    """Retarget a source animation onto a target rig: its rig parameters per frame (thesis fig. 3.2).

    Motion transfer (deformation transfer, E1..E5, eq. 3.3) gives desired target meshes; rig
    parameter recovery (Em + wu Eu + ws Es, eq. 3.5) turns them into the target's parameters.

    Args:
        source: a rigged glTF path or :class:`~torchretarget.rig.Rig` (its ``animation`` is used), a
            mesh sequence (folder, glob or list of OBJ files), or ``(reference, poses, faces)`` tensors.
        target: the target's rigged glTF path or :class:`~torchretarget.rig.Rig`.
        markers: ``(M, 2)`` (source vertex, target vertex) pairs, a marker file (``.cons``/YAML) or an
            inline list; None (two rigs only): :func:`shared_joint_markers`.
        first_params: the target's first-frame parameters: None (rig defaults), ``{name: value}`` over
            the defaults, or ``(P,)``.
        fps: sampling rate of the glTF animation (output rate ``fps / step``).
        animation: glTF animation name or index (None: the first).
        source_reference: rest mesh of a mesh-sequence source (None: its first mesh).
        start, stop, step: frames of the source animation used.
        target_controllers: a controllers YAML for the target (when ``target`` is a path).
        solve_first_frame: recover frame 0 from the transfer of source frame 0 (starting from
            ``first_params``) instead of using ``first_params`` as given.
        marker_directions: see :func:`shared_joint_markers` (the config's ``markers.directions``).
        transfer: :class:`~torchretarget.config.rig_retarget.TransferOptions`: the weights w1..w5 and E5's
            sidedness, the correspondence and the meshes' welding (the config's ``weights``,
            ``correspondence`` and ``solve`` sections; None: their defaults; ``weights.w5`` None: 1, an
            animation).
        recovery: :class:`~torchretarget.config.rig_retarget.RetargetRecoveryOptions` (the config's
            ``recovery`` section; a plain :class:`~torchretarget.config.rig_recovery.RecoveryOptions` takes
            the other fields' defaults; None: every default): the weights ``wu``, ``ws``, the solver, which
            parameters are solved (``solve``, ``parameters``, ``hold``, ``hold_redundant``), the prior
            (``prior``, ``prior_to``), loops (``periodic``, ``periodic_weight``) and ``unwrap``; see the
            config reference in README.md for each field.
        **deprecated: the keywords of version 0.1 that these options replace (``w1``..``w5``,
            ``two_sided``, ``correspondence_options``, ``weld_tolerance``, ``proximity``, ``wu``, ``ws``,
            ``solve``, ``mode``, ``max_iter``, ``recovery_options``, ``parameters``, ``prior``,
            ``prior_to``, ``hold``, ``hold_redundant``, ``periodic``, ``unwrap``): still applied on top
            of ``transfer`` / ``recovery``, with a DeprecationWarning; removed in the next release.
        settle_first_frame: with ``solve_first_frame``, recover frame 1 from the solved frame 0, solve
            frame 0 once more started from frame 1's parameters, and the clip from it (no kink between
            frames 0 and 1; the clip is recovered once); after the clip, frame 0 is settled once more from
            the clip's own frame 1 (and a loop's ends joined again).
        skin_blend: with two rigs, the desired meshes from the source's joint rotations blended by the
            target's skin weights (:mod:`torchretarget.transfer.skinned`; no stretch across joints),
            the body placed by the target's own skinning at the transfer's centroid
            (:func:`~torchretarget.transfer.skinned.skin_placement`), each smaller piece where it hangs
            on the larger ones.
        skin_smooth: with ``skin_blend``, neighbour-averaging iterations of the target's skin weights
            first (0: as the rig has them; 10 and 40 changed nothing on Walking).
        skin_pull_joints: with ``skin_blend``, joint name or glob -> the ARAP pull of the triangles skinned to
            it (:func:`~torchretarget.transfer.skinned.triangle_pull`; None or empty: 0.2 everywhere).
        skin_pull_stretch: with ``skin_pull_joints``, the pulls above 0.2 scaled up (x1, 1.5, 2, 2.5, 3) as far as
            the desired edge-stretch p95 stays within this multiple of the source's
            (:func:`~torchretarget.transfer.skinned.stretch_bounded_pull`; ``metrics["transfer"]["skin_pull"]``
            has the scale chosen); None: the pulls as given.
        skin_pull_scaled: with ``skin_pull_stretch``, the keys of ``skin_pull_joints`` scaled (None or empty:
            every pull above 0.2).
        joint_pairs: with two rigs, keep only correspondence pairs whose triangles the rigs skin to
            joints of one name (or parent/child): :func:`joint_consistent_pairs`.
        threads: torch threads of the recovery (None: torch's setting).
        log: a logger for stage summaries.
        progress: progress bars.

    Returns:
        :class:`RigRetargetResult` with ``params (F, P)``, ``names``, ``desired (F, V, 3)``,
        ``recovered (F, V, 3)``, ``faces``, ``metrics``...

    Raises:
        InputError: missing files, markers out of range or too few, unknown first-frame names or
            values out of bounds, automatic markers without two rigs.
        TypeError: an unknown keyword, or options of the wrong type.

    Example:
        >>> res = retarget_rig("RobotExpressive.glb", "QuaterniusCasualFemale.glb", animation="Walking",
        ...                    stop=8)                                               # doctest: +SKIP
        >>> res.params.shape, res.recovered.shape                                    # doctest: +SKIP
        (torch.Size([8, 72]), torch.Size([8, 8958, 3]))
    """
    log = log or logging.getLogger("torchretarget.rig_retarget")
    t_start = time.perf_counter()
    topt, rc = api_options(transfer, recovery, deprecated)
    w = topt.weights
    tgt = _as_rig(target, target_controllers)
    if skin_pull_joints:  # (checked before the transfer's minutes: a misspelt joint or a bad pull)
        from ..transfer.skinned import triangle_pull
        triangle_pull(tgt, skin_pull_joints)
    src = load_source_animation(source, animation, fps, reference=source_reference, start=start, stop=stop,
                                step=step)
    if (skin_pull_joints or skin_pull_stretch is not None) and not (skin_blend and src.rig is not None):
        warn("desired.skin_pull_joints / skin_pull_stretch: used by the skin blend only, which this run does not "
             "make (" + ("desired.skin_blend is off" if not skin_blend else "the source is a mesh sequence, not a rig")
             + "): ignored")
    elif skin_pull_stretch is not None and not skin_pull_joints:
        warn("desired.skin_pull_stretch: scales the pulls of desired.skin_pull_joints, which names none: ignored")
    log.info("source: %d frames, %d vertices; target: %d vertices, %d joints, %d parameters", len(src.frames),
             src.reference.shape[0], tgt.n_vertices, tgt.n_joints, tgt.n_params)
    m_source = "markers"
    if markers is None:
        if src.rig is None:
            raise InputError("markers: required for a mesh-sequence source (automatic markers need two rigs "
                             "with shared joint names)")
        markers = shared_joint_markers(src.rig, tgt, directions=marker_directions)
        m_source = "markers (from shared joint names)"
        log.info("markers: %d pairs from the joints both rigs name alike", markers.shape[0])
    else:
        if isinstance(markers, (str, pathlib.Path)):
            m_source = str(markers)
        markers = load_markers(markers)
    markers = validate_markers(markers, src.reference.shape[0], tgt.n_vertices, source=m_source)
    first = first_frame_params(tgt, first_params)
    with torch.no_grad():
        target_ref = tgt.forward(tgt.default_params()).vertices[0].double()
    if rc.parameters not in ("auto", "all"):
        raise InputError(f"recovery.parameters: expected 'auto' or 'all', got {rc.parameters!r}")
    if rc.prior_to not in ("source", "first", "motion"):
        raise InputError(f"recovery.prior_to: expected 'source', 'first' or 'motion', got {rc.prior_to!r}")
    from ..recover.chooser import choose_parameters, redundant_parameters, source_prior_targets
    from ..recover.unwrap import unwrap_rotations
    src_params = None  # the source's clip as its rig's parameters (chooser, skin blend, prior, figures)
    if src.rig is not None:
        with torch.no_grad():
            src_params = src.rig.params_from_animation(src.animation, fps=src.fps, warn=False)[src.frames]
    follow = rc.prior_to in ("source", "motion") and src_params is not None

    def prior_targets(base, frames=None):
        """``(F, P)`` where the prior pulls each frame (None: ``first``, recover_rig_params's default);
        ``frames``: those source frames only, in that order, ``base`` at the first of them."""
        sp = src_params if frames is None else src_params[frames]
        return source_prior_targets(tgt, src.rig, sp, base, relative=rc.prior_to == "motion").to(tgt.dtype) \
            if follow else None

    solve, prior, hold, max_iter = rc.solve or None, rc.prior, rc.hold, rc.max_iter
    choice, solve_first, prior_first, user_solve = None, solve, prior, solve
    if solve is None and rc.parameters == "auto":
        choice = choose_parameters(tgt, src.rig, src_params)
        if hold is None:
            solve, solve_first = choice.solve, choice.solve_first
        else:
            names = list(tgt.param_names)
            prior_first = choice.prior_weights(names, prior, hold, first_frame=True)
            # prior_to: motion pulls the rotations the source moves towards its motion, a little harder
            motion = rc.prior_to == "motion" and follow
            prior = choice.prior_weights(names, prior, hold, moving=rc.motion_weight if motion else None,
                                         slow_below=rc.slow_below if motion else 0.0)
        log.info("parameters: %d solved, %d more on the first frame, %d held (from what the source moves)",
                 len(choice.solve), len(choice.solve_first) - len(choice.solve), len(choice.held))
    held_redundant = []
    if user_solve is None and rc.hold_redundant:
        # a joint whose children redo any pose of it (the root above feet and body) is an exact null space
        held_redundant = redundant_parameters(tgt)
        red = set(held_redundant)
        solve = [n for n in (solve or tgt.param_names) if n not in red]
        solve_first = [n for n in (solve_first or tgt.param_names) if n not in red]
        if held_redundant:
            log.info("held (redundant: other parameters reproduce them): %s", ", ".join(held_redundant))
    loop = is_loop(src.poses) if rc.periodic is None else bool(rc.periodic)
    # the solver's options as the recovery section has them (mode and the periodic pull: the clip's solve only)
    rec_kw = {k: v for k, v in rc.solver_kwargs().items() if k != "mode"}
    rec_kw.update(solve=solve, threads=threads, prior=prior)
    # the reweighted rounds: the clip's solve and frame 0's settle after it (the first-frame probe and the
    # settle before the clip compare plain Em)
    clip_kw = dict(rec_kw, reweight=rc.reweight, reweight_above=rc.reweight_above)
    # what the chooser holds on the clip's frames (held, and slow with prior_to: motion), of the solved ones
    solved_names = set(solve or tgt.param_names)
    # (with recovery.hold: null the first solve held nothing: the rounds then hold nothing either)
    held_clip = [] if choice is None or rc.hold is None else [n for n in choice.held_names(rc.slow_below if rc.prior_to == "motion"
                                                                        and follow else 0.0) if n in solved_names]
    if held_clip and rc.reweight_hold and rc.reweight:
        # the null space the first solve settled stays settled: only what the source moves chases the worst vertex
        clip_kw["reweight_hold"] = held_clip

    mt = build_transfer(src.reference, src.faces, target_ref, tgt.faces, markers, topt, marker_source=m_source,
                        progress=progress,
                        rigs=(src.rig, tgt) if (joint_pairs and src.rig is not None) else None)
    seconds = dict(mt.seconds)
    log.info("correspondence: %s", mt.correspondence.summary())
    if solve_first_frame:
        # frame 0 alone through the transfer (no E5), then recovered starting from the given parameters
        t0 = time.perf_counter()
        d0 = mt.transfer.transfer(src.poses[:1], progress=False)
        kw = dict(rec_kw, solve=solve_first, prior=prior_first)
        at0 = prior_targets(first)
        if at0 is not None:
            kw["prior_params"] = torch.cat([first[None].to(at0.dtype), at0[:1]])
        r0 = _solve_first(tgt, first, d0, **kw)
        first = r0.params[1].clone()
        seconds["first_frame"] = time.perf_counter() - t0
        log.info("first frame solved: %d iterations, max vertex error %.4g of the diagonal",
                 int(r0.iterations[1]), float(r0.relative_error[1]))
    with torch.no_grad():
        initial = tgt.forward(first).vertices[0].double()
    t0 = time.perf_counter()
    desired = mt.transfer.transfer(src.poses, initial=initial, progress=progress, two_sided=w.two_sided)
    skin_pull = None  # the stretch-bounded pull's choice, when asked for
    if skin_blend and src.rig is not None:
        # across a joint the per-triangle transfer hands neighbouring triangles two segments' rotations
        # and the mesh stretches between them: the target's skin weights blend the source's joints
        from ..transfer.skinned import SkinnedTransfer, rigid_triangles, skin_gradients, skin_placement, triangle_pull
        grads = skin_gradients(src.rig, src_params, tgt, mt.correspondence.rotation, smooth=skin_smooth)
        # the pieces placed as the skin places them (a joint's pieces move as one), the transfer's travel
        placed = skin_placement(src.rig, src_params, tgt, mt.correspondence.rotation, travel=desired)
        # the joint triangles (skinned to several joints) take the rotations their neighbours allow (ARAP)
        blend, free = SkinnedTransfer(target_ref, tgt.faces, topt.solve.weld_tolerance), ~rigid_triangles(tgt)

        def blend_solve(joints):
            return blend.solve(grads, placed, free=free,
                               pull=triangle_pull(tgt, joints, smooth=skin_smooth) if joints else None)
        if skin_pull_stretch is not None and skin_pull_joints:
            # the chest's pull as high as this clip's stretch allows (one factor, the gradients reused)
            from ..transfer.skinned import stretch_bounded_pull
            src_p95 = max(_stretch(src.reference, src.poses, src.faces)["p95"], 1e-12)
            desired, scale, tried = stretch_bounded_pull(
                blend_solve, lambda y: _stretch(target_ref, y, tgt.faces)["p95"] / src_p95,
                skin_pull_joints, float(skin_pull_stretch), scaled=skin_pull_scaled)
            skin_pull = {"limit": float(skin_pull_stretch), "scale": scale, "scaled": list(skin_pull_scaled or []),
                         "tried": [{"scale": a, "stretch_ratio": b} for a, b in tried]}
            log.info("skin pull: x%g (stretch p95 / source's per rung: %s)", scale,
                     ", ".join(f"x{a:g} {b:.3f}" for a, b in tried))
        else:
            desired = blend_solve(skin_pull_joints)
        desired = desired.float()
    seconds["transfer"] = time.perf_counter() - t0
    log.info("transfer: %d frames in %.2f s", desired.shape[0], seconds["transfer"])
    desired = desired.to(tgt.dtype)
    if solve_first_frame and desired.shape[0] > 1 and settle_first_frame:
        # frame 0 came from a solve of its own, started at the rest pose: it may sit in another basin
        # than frame 1 (a twist frame 1 then undoes in one step, a kink in every curve)
        t0 = time.perf_counter()
        first = _settle_first(tgt, first, desired, max_iter=max_iter, prior_targets=prior_targets if follow else None,
                              **{k: v for k, v in rec_kw.items() if k != "max_iter"})
        seconds["first_frame_settled"] = time.perf_counter() - t0
    res = recover_rig_params(tgt, desired, first, mode=rc.mode, progress=progress, periodic=loop,
                             periodic_weight=rc.periodic_weight, prior_params=prior_targets(first), **clip_kw)
    seconds["recovery"] = res.seconds
    if solve_first_frame and desired.shape[0] > 1 and settle_first_frame:
        # the clip's frame 1 moved on from frame 0 along the near null spaces (Running's Neck.rx -0.79
        # -> -0.74): frame 0 once more from the clip's own frame 1, so the curves start without a step
        t0 = time.perf_counter()
        # reweighted as the clip was (frame 0 is one of the clip's frames: Walking's and Wave's worst)
        first = _settle_first(tgt, first, desired, second=res.params[1], max_iter=max_iter,
                              prior_targets=prior_targets if follow else None,
                              **{k: v for k, v in clip_kw.items() if k != "max_iter"})
        params = res.params.clone()
        params[0] = first
        if loop and rc.periodic_weight > 0 and params.shape[0] > 2:  # the ends meet again, as recover_rig_params joins them
            from ..recover.recovery import close_rig_loop
            params = close_rig_loop(tgt, params, res.solved)
        res = res._replace(params=params)
        seconds["first_frame_settled"] += time.perf_counter() - t0
    if rc.unwrap:
        # whole turns of a rotation vector are no motion: measure spans and loop closure on the same
        # rotations made continuous, frame 0 near the source's frame 0 (joints of one name) or the first
        # frame's values
        ref = first.double().clone()
        if src.rig is not None:
            sp0 = src_params[0]
            s_index = {n: i for i, n in enumerate(src.rig.param_names)}
            for k, n in enumerate(tgt.param_names):
                if n in s_index:
                    ref[k] = float(sp0[s_index[n]])
        res = res._replace(params=unwrap_rotations(tgt, res.params, ref.to(res.params.dtype)))
    with torch.no_grad():
        outs = [tgt.forward(res.params[i:i + 64]) for i in range(0, res.params.shape[0], 64)]
    recovered = torch.cat([o.vertices for o in outs])
    joints = torch.cat([o.joints for o in outs])
    # from the final parameters (res's own errors predate the settle of frame 0 and the unwrap)
    log.info("recovery: %d frames in %.2f s, max vertex error %.4g of the diagonal", res.params.shape[0],
             res.seconds, float((recovered - desired).norm(dim=-1).max()) / float(tgt.diagonal))

    with torch.no_grad():
        ref_joints = tgt.forward(first).joints[0]
    metrics = retarget_metrics(tgt, res.params, desired, recovered, joints, ref_joints)
    src_diag = float((src.reference.max(0).values - src.reference.min(0).values).norm())
    loop_fig = {"periodic": loop, "source_loop": is_loop(src.poses),
                "recovered_first_last": loop_closure(res.params, tgt.param_scale)}
    if src.rig is not None:
        loop_fig["source_first_last"] = loop_closure(src_params, src.rig.param_scale)
    skate = foot_skate(src.joints, joints, src.rig, tgt) if src.joints is not None else None
    ranges = None
    if src.rig is not None:
        ranges = parameter_ranges(src_params, src.rig, res.params, tgt)
    metrics = {
        "frames": int(res.params.shape[0]), "source_frames": src.frames, "target_vertices": int(tgt.n_vertices),
        "parameters": int(tgt.n_params), "solved": int(len(res.solved)), "markers": int(markers.shape[0]),
        "marker_source": m_source, "first_frame": "solved" if solve_first_frame else "given",
        "transfer": {"correspondence": mt.correspondence.summary(), "solve": mt.transfer.stats,
                     "source_jitter_relative": jitter(src.poses) / src_diag,
                     "desired_jitter_relative": metrics.pop("desired_jitter_relative"),
                     "edge_stretch": _stretch(target_ref, desired.double(), tgt.faces),
                     "source_edge_stretch": _stretch(src.reference, src.poses, src.faces),
                     "recovered_edge_stretch": _stretch(target_ref, recovered.double(), tgt.faces),
                     "weights": {k: getattr(mt.transfer.weights, k) for k in ("w1", "w2", "w3", "w4", "w5")},
                     "two_sided": w.two_sided,
                     "skin_blend": bool(skin_blend and src.rig is not None), "skin_pull": skin_pull},
        "recovery": {**metrics, "iterations_mean": float(res.iterations[1:].float().mean())
                     if res.params.shape[0] > 1 else 0.0, "evaluations": int(res.evaluations.sum()),
                     "weights": {"wu": rc.wu, "ws": rc.ws, "prior": rec_kw["prior"] if isinstance(rec_kw["prior"], float)
                                 else "per parameter", "hold": hold, "prior_to": rc.prior_to if follow else "first"},
                     "mode": rc.mode, "loop": loop_fig,
                     "parameters": {**(choice.summary() if choice is not None else
                                     {"solved": int(len(res.solved)), "mode": "given" if user_solve is not None
                                      else "all"}), "held_redundant": held_redundant,
                                    "held_on_clip": held_clip}},
        "foot_skate": skate,
        "parameter_ranges": ranges,
        "seconds": {**seconds, "total": time.perf_counter() - t_start},
    }
    return RigRetargetResult(res.params, list(tgt.param_names), desired.float(), recovered.float(), tgt.faces,
                             metrics, src.poses.float(), src.faces, joints.float(), markers,
                             [tgt.param_names[i] for i in res.solved.tolist()],
                             None if src.joints is None else src.joints.float())


# ---------------------------------------------------------------------------------------------- the task

def run(cfg, out_dir: pathlib.Path, log: logging.Logger) -> dict:
    """Run ``task: rig_retarget`` into ``out_dir`` (a fresh folder); returns the summary the CLI prints."""
    from ..io.files import write_json, write_npz
    from ..rig import save_animation

    out_dir = pathlib.Path(out_dir)
    s, m, o = cfg.source, cfg.markers, cfg.output
    tgt = load_rig(cfg.target.path, cfg.target.controllers)
    first = first_frame_params(tgt, dict(cfg.first_frame.values), where="first_frame.values")
    markers = None
    if m.file is not None:
        markers = m.file
    elif m.pairs:
        markers = [list(p) for p in m.pairs]
    source = s.path if s.path is not None else (s.meshes if isinstance(s.meshes, (str, pathlib.Path))
                                                 else list(s.meshes))
    if s.path is not None and s.controllers is not None:
        source = load_rig(s.path, s.controllers)
    res = retarget_rig(
        source, tgt, markers, first, fps=s.fps, animation=s.animation, source_reference=s.reference, start=s.start,
        stop=s.stop, step=s.step, solve_first_frame=cfg.first_frame.solve, marker_directions=m.directions,
        transfer=TransferOptions.from_config(cfg), recovery=cfg.recovery, skin_blend=cfg.desired.skin_blend,
        skin_pull_joints=dict(cfg.desired.skin_pull_joints),
        skin_pull_stretch=cfg.desired.skin_pull_stretch,
        skin_pull_scaled=list(cfg.desired.skin_pull_scaled),
        threads=cfg.run.threads or 1, log=log, progress=cfg.run.progress)

    fps = s.fps / s.step
    names = res.names
    write_json(out_dir / "rig_params.json", {"names": names, "values": res.params, "fps": fps,
                                             "units": list(getattr(tgt, "param_units", [])),
                                             "solved": res.solved,
                                             "frames": res.metrics["source_frames"]})
    write_npz(out_dir / "transfer.npz", desired=res.desired.numpy(), recovered=res.recovered.numpy(),
              faces=res.faces.numpy(), params=res.params.float().numpy(), markers=res.markers.numpy())
    if o.glb:
        save_animation(tgt, out_dir / "retargeted.glb", res.params, fps=fps, name=o.animation_name)
    write_json(out_dir / "metrics.json", res.metrics)
    if o.curves:
        from ..render.curves import plot_param_curves
        moving = (res.params.max(0).values - res.params.min(0).values) / tgt.param_scale
        keep = torch.argsort(moving, descending=True)[:o.max_curves].sort().values
        plot_param_curves(out_dir / "param_curves.png", [names[i] for i in keep], res.params[:, keep], fps,
                          keyframes=[0], title=f"{cfg.name}: retargeted rig parameters")
    if o.gif:
        from ..io.animation import write_gif
        from ..render.mesh3d import render_meshes, side_by_side, stack_rows
        size = (o.gif_size, o.gif_size)
        rows = []
        for view in [o.view] + ([o.second_view] if o.second_view else []):
            a = render_meshes(res.source, res.source_faces, size=size, view=view, color=(0.85, 0.6, 0.45),
                              progress=cfg.run.progress)
            b = render_meshes(res.recovered, res.faces, size=size, view=view, progress=cfg.run.progress)
            rows.append(side_by_side(a, b))
        write_gif(out_dir / "side_by_side.gif", stack_rows(rows), fps=o.gif_fps or fps, workers=cfg.run.threads or None)
    rec = res.metrics["recovery"]
    return {"frames": res.metrics["frames"], "markers": res.metrics["markers"],
            "parameters": f"{res.metrics['solved']} solved of {res.metrics['parameters']}",
            "max vertex error": f"{rec['vertex_error']['max_relative'] * 100:.3f} % of the diagonal",
            "mean vertex error": f"{rec['vertex_error']['mean_relative'] * 100:.3f} % of the diagonal",
            "seconds": round(res.metrics["seconds"]["total"], 2)}
