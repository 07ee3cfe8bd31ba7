"""The differentiable rig: parameters ``(B, P)`` to vertices ``(B, V, 3)`` and joints ``(B, J, 3)``.

Built from a skinned glTF model and a list of controllers (see :mod:`torchretarget.rig.controllers`).
What the rig does, and why:

* **Rest pose = bind pose.** Joint rest transforms are rebuilt from the inverse bind matrices:
  ``world_bind(j) = mesh_world @ inverse(IBM_j)``, with ``mesh_world`` the world transform of the
  (first) mesh node using the skin, so that all-zero parameters reproduce the stored vertices
  (transformed by the mesh node's world transform, identity in most files). Many files store a
  node pose that is not the bind pose (RobotExpressive, Quaternius); their animations still play
  right because channels replace local transforms.
* **The default rig represents every channel the file's animations drive** (FK of every joint,
  translations and scales wherever a clip moves them off the bind pose, morph weights), so
  ``sample_animation`` reproduces what a glTF viewer plays; channels on nodes that move no vertex
  are ignored. Scale parameters ride in the local "rotation" (``R diag(1 + s)``), so forward
  kinematics and the recovery's energy need no scale input.
* **Skinned meshes ignore their node transform** (glTF rule): vertex = sum_j w_j W_j IBM_j v.
  Meshes without a skin follow their node's world transform (rigidly attached to the joint above).
* **Weights are normalised** per vertex when the rig is built (as three.js does for malformed
  files): real files store sums from 0.185 to 1.755, and unnormalised weights would shrink or
  inflate the bind pose.
* Vertices keep the file's order: mesh nodes in node order, their primitives in order, each
  primitive's vertices as stored (nothing welded).

Convention: file units, right-handed, y up (glTF); rotation parameters in radians.
"""
from __future__ import annotations

import fnmatch
import math
import pathlib
from dataclasses import dataclass
from typing import Dict, List, NamedTuple, Optional, Sequence, Tuple, Union

import numpy as np
import torch

from ..core.checks import as_tensor, check_finite
from ..core import errors
from ..core.errors import ConfigError, InputError
from ..io.gltf import GltfModel, load_gltf, quat_to_matrix, sample_pose, trs_matrix
from .controllers import (AggregateSpec, FKSpec, IKSpec, MorphSpec, ScaleSpec, TranslationSpec, controller_name,
                          default_specs, merge_specs, parse_controllers, read_controllers_file)
from .rotations import axis_angle_to_matrix, matrix_to_axis_angle, rotation_between, unwrap_axis_angle
from .skeleton import Skeleton
from .skinning import _lbs

PathLike = Union[str, pathlib.Path]


class RigOutput(NamedTuple):
    """What a rig produces: ``vertices (B, V, 3)`` and joint positions ``(B, J, 3)``, file units."""

    vertices: torch.Tensor
    joints: torch.Tensor


class RigBase:
    """What the recovery needs from a rig; :class:`Rig` and :class:`BlackBoxRig` provide it.

    Attributes:
        param_names: ``P`` names.
        lower, upper: ``(P,)`` bounds (``-inf``/``inf`` where unbounded).
        param_scale: ``(P,)`` typical size of a unit change (1 for radians, scale factors and weights;
            10 % of the model's bounding-box diagonal for lengths, about what a radian moves a limb),
            used to make the temporal term and the optimiser's variables unit-free.
        controllers: controller name -> indices of its parameters.
        bone_pairs: ``(K, 2)`` int64 joint index pairs (parent, child) for bone lengths.
    """

    param_names: List[str]
    lower: torch.Tensor
    upper: torch.Tensor
    param_scale: torch.Tensor
    controllers: Dict[str, List[int]]
    bone_pairs: torch.Tensor
    n_vertices: int
    n_joints: int

    @property
    def n_params(self) -> int:
        return len(self.param_names)

    def default_params(self) -> torch.Tensor:
        """``(P,)`` the rest pose's parameters."""
        return self._default.clone()

    def __call__(self, params, **kwargs) -> RigOutput:
        return self.forward(params, **kwargs)

    def check_params(self, params, name: str = "params") -> Tuple[torch.Tensor, bool]:
        """``(B, P)`` tensor of the rig's dtype from ``(P,)`` or ``(B, P)``; says whether it was unbatched."""
        t = as_tensor(params, name, dtype=self._default.dtype)
        if t.dim() not in (1, 2) or t.shape[-1] != self.n_params:
            raise InputError(f"{name}: expected shape ({self.n_params},) or (B, {self.n_params}) for a rig with "
                             f"{self.n_params} parameters, got {tuple(t.shape)}")
        check_finite(t, name)
        return (t[None], True) if t.dim() == 1 else (t, False)

    def resolve(self, solve: Optional[Sequence[str]]) -> torch.Tensor:
        """Indices of the parameters named by ``solve``: parameter names, controller names, or glob
        patterns over either (``"*.rx"``, ``"UpperLeg*"``). None or empty: all parameters.

        Raises:
            InputError: an entry matches nothing.
        """
        if solve is None or len(solve) == 0:
            return torch.arange(self.n_params)
        if isinstance(solve, str):
            solve = [solve]
        picked: List[int] = []
        index = {n: i for i, n in enumerate(self.param_names)}
        for entry in solve:
            hits: List[int] = []
            if entry in index:
                hits = [index[entry]]
            elif entry in self.controllers:
                hits = list(self.controllers[entry])
            else:
                for cname, idx in self.controllers.items():
                    if fnmatch.fnmatchcase(cname, entry):
                        hits += list(idx)
                hits += [i for n, i in index.items() if fnmatch.fnmatchcase(n, entry)]
            if not hits:
                raise InputError(f"solve: {entry!r} matches no parameter or controller of the rig "
                                 f"(parameters look like {', '.join(self.param_names[:4])}...)")
            picked += hits
        return torch.as_tensor(sorted(set(picked)), dtype=torch.long)


@dataclass
class _IK:
    name: str
    nodes: Tuple[int, int, int]  # node positions of root, middle, end
    parent: int  # node position of the root's parent, -1 if none
    effector: torch.Tensor  # (3,) param indices (P = padding zero)
    pole_idx: torch.Tensor  # (3,) param indices
    rest_end: torch.Tensor  # (3,) world
    rest_pole: torch.Tensor  # (3,) world


class Rig(RigBase):
    """A batched, differentiable rig on top of a glTF skeleton (use :func:`load_rig`).

    Attributes:
        param_names, lower, upper, param_scale, controllers, bone_pairs: see :class:`RigBase`.
        joint_names: ``J`` joint names (depth-first order of the scene).
        faces: ``(T, 3)`` int64 triangles over the rig's vertices.
        rest_vertices: ``(V, 3)`` bind-pose vertices (before skinning, morphs off).
        diagonal: the bind pose's bounding-box diagonal (file units).
    """

    def __init__(self, model: GltfModel, specs: Optional[list] = None, dtype: torch.dtype = torch.float32,
                 source: str = "controllers", include_default: bool = False):
        self.model = model
        self.path = model.path
        if not model.skins or not any(mn.skin is not None for mn in model.mesh_nodes):
            raise InputError(f"{model.path}: the model has no skinned mesh; a rig needs a glTF skin "
                             f"(skins: {len(model.skins)}, mesh nodes: {len(model.mesh_nodes)})")
        order = model.order
        pos = {node: k for k, node in enumerate(order)}
        self._node_of = list(order)
        self._pos = pos
        parents = [pos[int(model.parents[i])] if model.parents[i] >= 0 else -1 for i in order]
        # rest (node) world transforms, then the bind pose from the inverse bind matrices
        local_rest = trs_matrix(model.rest_translation, model.rest_rotation, model.rest_scale)
        world_rest = np.zeros((len(model.names), 4, 4))
        for i in order:
            p = model.parents[i]
            world_rest[i] = local_rest[i] if p < 0 else world_rest[p] @ local_rest[i]
        bind_world: Dict[int, np.ndarray] = {}
        skin_mesh_world = []
        for k, skin in enumerate(model.skins):
            users = [mn for mn in model.mesh_nodes if mn.skin == k]
            m = world_rest[users[0].node] if users else np.eye(4)
            skin_mesh_world.append(m)
            for j, ibm in zip(skin.joints, skin.inverse_bind):
                if j not in bind_world:
                    bind_world[j] = m @ np.linalg.inv(ibm)
        world_b = np.zeros_like(world_rest)
        local_b = local_rest.copy()
        for i in order:
            p = model.parents[i]
            if i in bind_world:
                world_b[i] = bind_world[i]
                local_b[i] = bind_world[i] if p < 0 else np.linalg.solve(world_b[p], bind_world[i])
            else:
                world_b[i] = local_b[i] if p < 0 else world_b[p] @ local_b[i]
        rt, rr, rs = [], [], []
        for i in order:
            m = local_b[i]
            s = np.linalg.norm(m[:3, :3], axis=0)
            r = m[:3, :3] / np.maximum(s, 1e-12)
            if np.linalg.det(r) < 0:
                s[0], r[:, 0] = -s[0], -r[:, 0]
            u, _, vt = np.linalg.svd(r)  # re-orthonormalise (inverse-bind matrices are float32)
            rt.append(m[:3, 3])
            rr.append(u @ vt)
            rs.append(s)
        f64 = torch.float64
        self.skeleton = Skeleton([model.names[i] for i in order], parents, torch.tensor(np.array(rt), dtype=f64),
                                 torch.tensor(np.array(rr), dtype=f64), torch.tensor(np.array(rs), dtype=f64))
        self._world_bind = world_b
        joints_nodes = model.joint_nodes
        self.joint_names = [model.names[j] for j in joints_nodes]
        self._joint_pos = torch.as_tensor([pos[j] for j in joints_nodes], dtype=torch.long)
        self.n_joints = len(joints_nodes)
        joint_set = set(joints_nodes)

        def joint_parent(j: int) -> Optional[int]:
            p = model.parents[j]
            while p >= 0 and p not in joint_set:
                p = model.parents[p]
            return int(p) if p >= 0 else None

        jindex = {j: k for k, j in enumerate(joints_nodes)}
        self._all_bones = [(joint_parent(j), j) for j in joints_nodes if joint_parent(j) is not None]
        self._jindex = jindex

        # influences: (node position, offset matrix); vertices, weights, morphs
        infl_nodes: List[int] = []
        infl_off: List[np.ndarray] = []
        infl_index: Dict[tuple, int] = {}

        def influence(key, node, off) -> int:
            if key not in infl_index:
                infl_index[key] = len(infl_nodes)
                infl_nodes.append(pos[node])
                infl_off.append(off)
            return infl_index[key]

        verts, faces, rows, cols, vals = [], [], [], [], []
        morph_names, morph_rows, morph_defaults, morph_node = [], [], [], []
        mesh_targets: Dict[str, List[str]] = {}
        self.mesh_ranges: List[Tuple[int, int, int]] = []  # (node index, first vertex, end vertex)
        offset = 0
        zero_rows = 0
        for mn in model.mesh_nodes:
            start = offset
            m_first = len(morph_names)
            if mn.target_names:
                mesh_targets[model.names[mn.node]] = list(mn.target_names)
                for t, name in enumerate(mn.target_names):
                    morph_names.append((model.names[mn.node], name))
                    morph_defaults.append(float(mn.default_weights[t]))
                    morph_node.append(mn.node)
            for prim in mn.primitives:
                nv = len(prim.positions)
                verts.append(prim.positions)
                faces.append(prim.faces + offset)
                ids = np.arange(offset, offset + nv)
                if mn.skin is not None:
                    skin = model.skins[mn.skin]
                    w = prim.weights.copy()
                    total = w.sum(1)
                    bad = total <= 0
                    if bad.any():
                        zero_rows += int(bad.sum())
                        w[bad, 0] = 1.0
                        total = w.sum(1)
                    w = w / total[:, None]
                    for k in range(w.shape[1]):
                        use = w[:, k] > 0
                        for local_joint in np.unique(prim.joints[use, k]):
                            sel = use & (prim.joints[:, k] == local_joint)
                            node = skin.joints[int(local_joint)]
                            g = influence(("skin", mn.skin, int(local_joint)), node,
                                          skin.inverse_bind[int(local_joint)])
                            rows.append(ids[sel])
                            cols.append(np.full(int(sel.sum()), g))
                            vals.append(w[sel, k])
                else:
                    g = influence(("node", mn.node), mn.node, np.eye(4))
                    rows.append(ids)
                    cols.append(np.full(nv, g))
                    vals.append(np.ones(nv))
                for t in range(prim.targets.shape[0]):
                    morph_rows.append((m_first + t, offset, prim.targets[t]))
                offset += nv
            self.mesh_ranges.append((mn.node, start, offset))
        if zero_rows:
            errors.warn(f"{model.path}: {zero_rows} skinned vertices have all-zero weights; they follow their "
                        "first listed joint")
        self.n_vertices = offset
        rest_v = np.concatenate(verts, 0)
        self.faces = torch.as_tensor(np.concatenate(faces, 0), dtype=torch.long)
        weights = np.zeros((offset, len(infl_nodes)))
        np.add.at(weights, (np.concatenate(rows), np.concatenate(cols)), np.concatenate(vals))
        self._weights = torch.tensor(weights, dtype=f64)
        self._infl_nodes = torch.as_tensor(infl_nodes, dtype=torch.long)
        self._infl_off = torch.tensor(np.array(infl_off)[:, :3, :], dtype=f64)  # (G, 3, 4)
        self.rest_vertices = torch.tensor(rest_v, dtype=f64)
        deltas = np.zeros((len(morph_names), offset, 3))
        for m, off, d in morph_rows:
            deltas[m, off:off + len(d)] += d
        self._morph_deltas = torch.tensor(deltas, dtype=f64)
        self.morph_names = morph_names
        self._morph_node = morph_node
        self._morph_defaults = morph_defaults
        self._morph_default_t = torch.tensor(morph_defaults, dtype=f64)
        self.mesh_targets = mesh_targets

        # bounding-box diagonal of the bind pose: the length unit of the recovery's energies
        self._dtype = f64
        self._iks = []
        bind = self._evaluate_local(self.skeleton.rest_rotation[None], self.skeleton.rest_translation[None],
                                    torch.tensor([morph_defaults], dtype=f64).reshape(1, -1))
        v = bind.vertices[0]
        self.diagonal = float((v.max(0).values - v.min(0).values).norm())
        if not self.diagonal > 0:
            raise InputError(f"{model.path}: the bind pose has a zero-size bounding box")
        # nodes whose transform moves a vertex: the influences and their ancestors; channels on any
        # other node (a camera, a prop) are ignored
        movers = set()
        for k in infl_nodes:
            while k >= 0 and k not in movers:
                movers.add(k)
                k = int(parents[k])
        self._movers = sorted(movers)
        self._parent_scale = np.array([1.0 if parents[k] < 0 else
                                       float(np.cbrt(abs(np.linalg.det(world_b[order[parents[k]]][:3, :3]))))
                                       for k in range(len(order))])
        if specs is None or include_default:
            driven = self.driven_channels(range(len(model.animations)))
            roots = [self.joint_names[k] for k in range(self.n_joints) if joint_parent(joints_nodes[k]) is None]
            names_of = lambda ks: [self.skeleton.names[k] for k in ks]  # noqa: E731
            base = default_specs(self.joint_names, roots, mesh_targets, translated=names_of(driven["translation"]),
                                 scaled=names_of(driven["scale"]), rotated=names_of(driven["rotation"]))
            specs = base if specs is None else merge_specs(base, specs)
        self._compile(specs, source)
        self.bone_pairs = self._fixed_bones()
        scale = []
        for kind, node in self._param_kinds:
            if kind == "length":
                parent = self.skeleton.parents[node].item() if node >= 0 else -1
                s = 1.0
                if parent >= 0:
                    s = float(np.cbrt(abs(np.linalg.det(world_b[self._node_of[parent]][:3, :3]))))
                # 10 % of the diagonal: a radian of a limb moves its vertices about that much, so the
                # temporal term weighs translations and rotations alike (1 % made it lag 2-3x behind
                # clips that translate joints: CesiumMan's walk 0.21 % -> 0.06 % worst frame)
                scale.append(self.diagonal / 10.0 / max(s, 1e-12))
            else:
                scale.append(1.0)
        self.param_scale = torch.tensor(scale, dtype=f64)
        self.to(dtype)

    # ------------------------------------------------------------------------------------------
    # controllers

    def _compile(self, specs: list, source: str) -> None:
        names: List[str] = []
        lower: List[float] = []
        upper: List[float] = []
        default: List[float] = []
        kinds: List[Tuple[str, int]] = []
        controllers: Dict[str, List[int]] = {}
        npos = {name: k for k, name in enumerate(self.skeleton.names)}
        fk_nodes, fk_idx, tr_nodes, tr_idx, sc_nodes, sc_idx = [], [], [], [], [], []
        agg, iks, morph = [], [], []
        self.controller_specs = list(specs)

        def add(pname, lo, hi, d, kind, node) -> int:
            names.append(pname)
            lower.append(lo)
            upper.append(hi)
            default.append(d)
            kinds.append((kind, node))
            return len(names) - 1

        for spec in specs:
            cname = controller_name(spec)
            first = len(names)
            if isinstance(spec, (FKSpec, TranslationSpec, ScaleSpec)):
                node = npos[spec.joint]
                is_fk, is_sc = isinstance(spec, FKSpec), isinstance(spec, ScaleSpec)
                targets, rows = (fk_nodes, fk_idx) if is_fk else (sc_nodes, sc_idx) if is_sc else (tr_nodes, tr_idx)
                if node in targets:
                    raise ConfigError(f"{source}: joint {spec.joint!r} has two {spec.type} controllers")
                idx = [-1, -1, -1]
                lims = spec.limits_deg if is_fk else spec.limits
                prefix = spec.name or spec.joint
                for k, axis in enumerate(spec.axes):
                    a = "xyz".index(axis)
                    if is_fk:
                        lo, hi = (math.radians(lims[k][0]), math.radians(lims[k][1])) if lims else (-4 * math.pi,
                                                                                                    4 * math.pi)
                        idx[a] = add(f"{prefix}.r{axis}", lo, hi, 0.0, "rad", node)
                    elif is_sc:  # a factor 1 + p of the rest scale, kept positive
                        lo, hi = (lims[k][0], lims[k][1]) if lims else (-0.99, math.inf)
                        idx[a] = add(f"{prefix}.s{axis}", lo, hi, 0.0, "scale", node)
                    else:
                        lo, hi = (lims[k][0], lims[k][1]) if lims else (-math.inf, math.inf)
                        idx[a] = add(f"{prefix}.t{axis}", lo, hi, 0.0, "length", node)
                targets.append(node)
                rows.append(idx)
            elif isinstance(spec, AggregateSpec):
                lo, hi = math.radians(spec.limits_deg[0]), math.radians(spec.limits_deg[1])
                p = add(spec.name, lo, hi, math.radians(spec.default), "rad", -1)
                axis = np.asarray(spec.axis, dtype=np.float64)
                axis = axis / np.linalg.norm(axis)
                nodes = [npos[j] for j in spec.joints]
                gains = np.array([axis * g for g in spec.joints.values()])
                agg.append((p, torch.as_tensor(nodes, dtype=torch.long), torch.tensor(gains)))
            elif isinstance(spec, IKSpec):
                a, b, c = (npos[j] for j in spec.joints)
                lo, hi = spec.limits if spec.limits else (-math.inf, math.inf)
                eff = [add(f"{spec.name}.{ax}", lo, hi, 0.0, "length", -1) for ax in "xyz"]
                pole = [add(f"{spec.name}.pole_{ax}", lo, hi, 0.0, "length", -1) for ax in "xyz"] if spec.pole \
                    else [-1, -1, -1]
                wb = self._world_bind
                pa, pb, pc = (wb[self._node_of[k]][:3, 3] for k in (a, b, c))
                mid = pa + np.dot(pb - pa, pc - pa) / max(np.dot(pc - pa, pc - pa), 1e-12) * (pc - pa)
                bend = pb - mid
                if np.linalg.norm(bend) < 1e-6 * np.linalg.norm(pc - pa):  # straight chain: bend along the
                    # middle joint's local z axis, a common convention for knees and elbows
                    bend = wb[self._node_of[b]][:3, 2]
                    bend = bend - np.dot(bend, pc - pa) / np.dot(pc - pa, pc - pa) * (pc - pa)
                rest_pole = pb + bend / np.linalg.norm(bend) * np.linalg.norm(pb - pa)
                iks.append(_IK(cname, (a, b, c), int(self.skeleton.parents[a]), torch.as_tensor(eff),
                               torch.as_tensor(pole), torch.tensor(pc), torch.tensor(rest_pole)))
            elif isinstance(spec, MorphSpec):
                wanted = spec.targets or self.mesh_targets[spec.node]
                for t in wanted:
                    m = self.morph_names.index((spec.node, t))
                    d = min(max(self._morph_defaults[m], spec.limits[0]), spec.limits[1])
                    p = add(f"{spec.node}.morph.{t}", spec.limits[0], spec.limits[1], d, "weight", -1)
                    morph.append((p, m))
            controllers[cname] = list(range(first, len(names)))
        if not names:
            raise ConfigError(f"{source}: the rig has no parameters (no controllers)")
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ConfigError(f"{source}: parameter names {sorted(dup)} are used twice; rename a controller")
        n_p = len(names)
        pad = lambda idx: [[i if i >= 0 else n_p for i in row] for row in idx]  # noqa: E731 (P = the zero column)
        self.param_names = names
        self.controllers = controllers
        self._param_kinds = kinds
        self.param_units = [k for k, _ in kinds]
        self.lower = torch.tensor(lower, dtype=torch.float64)
        self.upper = torch.tensor(upper, dtype=torch.float64)
        self._default = torch.tensor(default, dtype=torch.float64)
        self._fk_nodes = torch.as_tensor(fk_nodes, dtype=torch.long)
        self._fk_idx = torch.as_tensor(pad(fk_idx), dtype=torch.long).reshape(-1, 3)
        self._tr_nodes = torch.as_tensor(tr_nodes, dtype=torch.long)
        self._tr_idx = torch.as_tensor(pad(tr_idx), dtype=torch.long).reshape(-1, 3)
        self._sc_nodes = torch.as_tensor(sc_nodes, dtype=torch.long)
        self._sc_idx = torch.as_tensor(pad(sc_idx), dtype=torch.long).reshape(-1, 3)
        self._agg = agg
        self._iks = iks
        for ik in iks:
            ik.effector = torch.as_tensor([i if i >= 0 else n_p for i in ik.effector.tolist()])
            ik.pole_idx = torch.as_tensor([i if i >= 0 else n_p for i in ik.pole_idx.tolist()])
        self._morph_param = torch.as_tensor([p for p, _ in morph], dtype=torch.long)
        self._morph_row = torch.as_tensor([m for _, m in morph], dtype=torch.long)

    # ------------------------------------------------------------------------------------------

    def to(self, dtype: torch.dtype) -> "Rig":
        """Cast the rig's tensors (float32 is fast; float64 for gradient checks)."""
        self._dtype = dtype
        self.skeleton.to(dtype)
        for k in ("_weights", "_infl_off", "rest_vertices", "_morph_deltas", "_morph_default_t", "lower", "upper",
                  "_default",
                  "param_scale"):
            if hasattr(self, k):
                setattr(self, k, getattr(self, k).to(dtype))
        for ik in getattr(self, "_iks", []):
            ik.rest_end, ik.rest_pole = ik.rest_end.to(dtype), ik.rest_pole.to(dtype)
        self._agg = [(p, nodes, gains.to(dtype)) for p, nodes, gains in getattr(self, "_agg", [])]
        return self

    @property
    def dtype(self) -> torch.dtype:
        return self._dtype

    def forward(self, params, active=None) -> RigOutput:
        """Evaluate the rig.

        Args:
            params: ``(P,)`` or ``(B, P)`` parameters (radians, parent units, weights).
            active: ignored (the black-box rig uses it to limit finite differences).

        Returns:
            :class:`RigOutput` with ``vertices (B, V, 3)`` and ``joints (B, J, 3)`` (a batch of one
            for unbatched input).

        Convention: file units, right-handed, y up.
        """
        p, _ = self.check_params(params)
        return self._forward(p)

    def _pose(self, p: torch.Tensor):
        """Local rotations and translations of every node, morph weights, padded params."""
        b = p.shape[0]
        sk = self.skeleton
        pad = torch.cat([p, p.new_zeros(b, 1)], 1)
        rot = sk.rest_rotation.expand(b, -1, -1, -1)
        if len(self._fk_nodes):
            d = axis_angle_to_matrix(pad[:, self._fk_idx])
            rot = rot.index_copy(1, self._fk_nodes, sk.rest_rotation[self._fk_nodes] @ d)
        for pi, nodes, gains in self._agg:
            d = axis_angle_to_matrix(p[:, pi, None, None] * gains)
            rot = rot.index_copy(1, nodes, rot[:, nodes] @ d)
        if len(self._sc_nodes):
            # scale folded into the local "rotation": forward kinematics multiplies it by the rest
            # scale, so R diag(1 + p) gives R diag(rest_scale * (1 + p)); the recovery's energy calls
            # _pose/_transforms and needs no change
            factor = 1.0 + pad[:, self._sc_idx]
            rot = rot.index_copy(1, self._sc_nodes, rot[:, self._sc_nodes] * factor[:, :, None, :])
        tr = sk.rest_translation.expand(b, -1, -1)
        if len(self._tr_nodes):
            tr = tr.index_add(1, self._tr_nodes, pad[:, self._tr_idx])
        morph = None
        if self._morph_deltas.shape[0]:
            morph = self._morph_default_t.expand(b, -1)
            if len(self._morph_param):
                morph = morph.index_copy(1, self._morph_row, p[:, self._morph_param])
        return rot, tr, morph, pad

    def _forward(self, p: torch.Tensor) -> RigOutput:
        rot, tr, morph, pad = self._pose(p)
        return self._evaluate_local(rot, tr, morph, pad)

    def _transforms(self, rot: torch.Tensor, tr: torch.Tensor, pad: Optional[torch.Tensor]):
        """Skinning transforms ``(B, G, 3, 4)`` (world times offset) and joint positions ``(B, J, 3)``."""
        sk = self.skeleton
        lin, wt = sk.forward_kinematics(rot, tr)
        for ik in (self._iks if pad is not None else []):
            rot = self._solve_ik(ik, rot, lin, wt, pad)
            lin, wt = sk.forward_kinematics(rot, tr)
        b = lin.shape[0]
        nl, nt = lin[:, self._infl_nodes], wt[:, self._infl_nodes]
        off = self._infl_off
        a = nl @ off[:, :, :3]
        t = (nl @ off[:, :, 3:])[..., 0] + nt
        return torch.cat([a, t[..., None]], -1), wt[:, self._joint_pos].reshape(b, -1, 3)

    def _evaluate_local(self, rot: torch.Tensor, tr: torch.Tensor, morph: Optional[torch.Tensor],
                        pad: Optional[torch.Tensor] = None) -> RigOutput:
        transforms, joints = self._transforms(rot, tr, pad)
        verts = _lbs(self._rest_with_morph(morph), self._weights, transforms)
        return RigOutput(verts, joints)

    def _rest_with_morph(self, morph: Optional[torch.Tensor]) -> torch.Tensor:
        rest = self.rest_vertices[None]
        if morph is not None and self._morph_deltas.shape[0]:
            rest = rest + torch.einsum("bm,mvc->bvc", morph, self._morph_deltas)
        return rest

    def skin_transforms(self, params) -> Tuple[torch.Tensor, torch.Tensor]:
        """Skinning transforms ``(B, G, 3, 4)`` and joint positions ``(B, J, 3)`` for ``params``.

        ``vertices = lbs_basis(params) @ transforms`` rearranged: used by the recovery to evaluate the
        vertex term without forming the vertices (see :func:`lbs_basis`).
        """
        p, _ = self.check_params(params)
        rot, tr, _, pad = self._pose(p)
        return self._transforms(rot, tr, pad)

    def lbs_basis(self, params) -> torch.Tensor:
        """``X (V, 4 G)`` with ``X[v, 4 g + a] = w_vg * [r_v, 1]_a``, so that the posed vertices are
        ``X @ M`` with ``M[4 g + a, c] = transforms[g, c, a]``; the rest positions ``r`` include the
        morph weights of ``params (P,)``. Exact for this rig: LBS is linear in the transforms."""
        p, _ = self.check_params(params)
        _, _, morph, _ = self._pose(p)
        rest = self._rest_with_morph(morph)[0]
        homog = torch.cat([rest, rest.new_ones(rest.shape[0], 1)], 1)
        return (self._weights[:, :, None] * homog[:, None, :]).reshape(rest.shape[0], -1)

    def _solve_ik(self, ik: _IK, rot, lin, wt, pad) -> torch.Tensor:
        a, b, c = ik.nodes
        pa, pb, pc = wt[:, a], wt[:, b], wt[:, c]
        target = ik.rest_end + pad[:, ik.effector]
        pole = ik.rest_pole + pad[:, ik.pole_idx]
        l1 = (pb - pa).norm(dim=-1, keepdim=True)
        l2 = (pc - pb).norm(dim=-1, keepdim=True)
        dv = target - pa
        dist = dv.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        u = dv / dist
        # keep the chain slightly bent: a straight chain has no defined bend plane
        d = torch.minimum(torch.maximum(dist, (l1 - l2).abs() * 1.0001 + 1e-6), (l1 + l2) * 0.9999)
        w = pole - pa
        v = w - (w * u).sum(-1, keepdim=True) * u
        v = v / v.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        cos_a = ((l1 * l1 + d * d - l2 * l2) / (2 * l1 * d)).clamp(-1.0, 1.0)
        sin_a = torch.sqrt((1 - cos_a * cos_a).clamp_min(1e-12))
        nb = pa + l1 * (cos_a * u + sin_a * v)
        nc = pa + d * u
        r1 = rotation_between(pb - pa, nb - pa)
        r2 = rotation_between((r1 @ (pc - pb)[..., None])[..., 0], nc - nb)
        s = self.skeleton.rest_scale
        la = lin[:, a]
        par = lin[:, ik.parent] if ik.parent >= 0 else torch.eye(3, dtype=lin.dtype).expand_as(la)
        new_a = r1 @ la
        loc_a = torch.linalg.solve(par, new_a) / s[a][None, None, :]
        new_b = r2 @ r1 @ lin[:, b]
        loc_b = torch.linalg.solve(new_a, new_b) / s[b][None, None, :]
        idx = torch.as_tensor([a, b])
        return rot.index_copy(1, idx, torch.stack([loc_a, loc_b], 1))

    def _fixed_bones(self) -> torch.Tensor:
        """``(K, 2)`` joint index pairs (parent, child) whose length no parameter changes: the bones the
        recovery's Eu keeps. A bone's length changes with a translation of the child or of a node
        between the two, a rotation of a node between them, or a scale of the parent, a node
        between them, or any ancestor."""
        pos = self._pos
        parents = self.skeleton.parents.tolist()
        moved_t = set(self._tr_nodes.tolist())
        moved_r = set(self._fk_nodes.tolist()) - set(self._joint_pos.tolist())
        scaled = set(self._sc_nodes.tolist())
        keep = []
        for p, c in self._all_bones:
            kp, k = pos[p], pos[c]
            between = []
            while k != kp:
                between.append(k)
                k = parents[k]
            above, k = [], kp
            while k >= 0:
                above.append(k)
                k = parents[k]
            if not (moved_t & set(between) or moved_r & set(between[1:]) or scaled & set(between[1:] + above)):
                keep.append((self._jindex[p], self._jindex[c]))
        return torch.as_tensor(keep, dtype=torch.long).reshape(-1, 2)

    # ------------------------------------------------------------------------------------------

    def driven_channels(self, animations: Sequence[int], tolerance: float = 1e-6) -> Dict[str, List[int]]:
        """Skeleton positions whose ``rotation`` (non-joint nodes only: joints always have FK),
        ``translation`` or ``scale`` the given animations (indices) move off the bind pose, among the
        nodes that move the mesh.

        A node an animation leaves alone plays its file transform (see :meth:`pose_from_animation`),
        so that counts too. "Moves" means by more than ``tolerance`` times the bind pose's diagonal
        (translations, in world units) or relatively (scales, rotation angles in radians).
        """
        model, sk = self.model, self.skeleton
        bind_r = sk.rest_rotation.double().numpy()
        bind_t = sk.rest_translation.double().numpy()
        bind_s = sk.rest_scale.double().numpy()
        joints = set(self._joint_pos.tolist())
        out: Dict[str, set] = {"rotation": set(), "translation": set(), "scale": set()}

        def moved(path: str, k: int, vals: np.ndarray) -> bool:
            if path == "translation":
                return np.abs(vals - bind_t[k]).max() * self._parent_scale[k] > tolerance * self.diagonal
            if path == "scale":
                return np.abs(vals / bind_s[k] - 1.0).max() > tolerance
            if k in joints:
                return False
            rel = np.einsum("ji,fjk->fik", bind_r[k], quat_to_matrix(vals))
            return np.abs(rel - np.eye(3)).max() > tolerance

        rest = {"translation": model.rest_translation, "rotation": model.rest_rotation, "scale": model.rest_scale}
        for a in animations:
            keyed: Dict[Tuple[str, int], np.ndarray] = {}
            for ch in model.animations[a].channels:
                if ch.path in out:
                    vals = ch.values
                    if ch.interpolation == "CUBICSPLINE":  # keys, and the tangents as offsets from them
                        vals = np.concatenate([vals[:, 1], vals[:, 1] + vals[:, 0], vals[:, 1] + vals[:, 2]])
                    keyed[(ch.path, ch.node)] = vals
            for k in self._movers:
                node = self._node_of[k]
                for path in out:
                    vals = keyed.get((path, node), rest[path][node][None])
                    if k not in out[path] and moved(path, k, vals):
                        out[path].add(k)
        return {path: sorted(ks) for path, ks in out.items()}

    def pose_from_animation(self, animation: Union[None, int, str] = None, fps: float = 30.0, times=None
                            ) -> Tuple[RigOutput, "np.ndarray"]:
        """Evaluate a glTF animation of the rig's own model exactly (every channel, not via the
        parameters): ``(RigOutput, pose)``."""
        pose = sample_pose(self.model, animation, times=times, fps=fps)
        order = self._node_of
        # the scale relative to the bind scale rides in the local linear part (see _pose)
        factor = pose.scale[:, order] / self.skeleton.rest_scale.double().numpy()
        rot = torch.tensor(quat_to_matrix(pose.rotation[:, order]) * factor[:, :, None, :], dtype=self._dtype)
        tr = torch.tensor(pose.translation[:, order], dtype=self._dtype)
        # Nodes the animation leaves alone keep the file's node transform (the glTF rule, as three.js
        # and Blender play it), not the bind pose: RobotExpressive's Walking does not animate
        # Shoulder.L, whose node pose lowers the arm from the bind T-pose.
        morph = None
        if self.morph_names:
            target_names = {mn.node: mn.target_names for mn in self.model.mesh_nodes}
            rows = [pose.weights[node][:, [target_names[node].index(t)]]
                    for (_, t), node in zip(self.morph_names, self._morph_node)]
            morph = torch.tensor(np.concatenate(rows, 1), dtype=self._dtype)
        return self._evaluate_local(rot, tr, morph), pose

    def params_from_animation(self, animation: Union[None, int, str] = None, fps: float = 30.0, times=None,
                              warn: bool = True) -> torch.Tensor:
        """The animation as parameters of this rig ``(F, P)`` (FK, translation and morph controllers;
        aggregates and IK are left at their defaults). Rotations are unwrapped over time."""
        pose = sample_pose(self.model, animation, times=times, fps=fps)
        order = self._node_of
        f = len(pose.times)
        out = self._default.to(torch.float64).expand(f, -1).clone()
        rot = torch.tensor(quat_to_matrix(pose.rotation[:, order]), dtype=torch.float64)
        tr = torch.tensor(pose.translation[:, order], dtype=torch.float64)
        sk_r = self.skeleton.rest_rotation.to(torch.float64)
        sk_t = self.skeleton.rest_translation.to(torch.float64)
        have = {"rotation": set(self._fk_nodes.tolist()), "translation": set(self._tr_nodes.tolist()),
                "scale": set(self._sc_nodes.tolist())}
        lost = [f"{self.skeleton.names[k]}.{path}"
                for path, ks in self.driven_channels([self.model.animation_index(animation)]).items()
                for k in ks if k not in have[path]]
        lost += [f"{self.skeleton.names[k]}.rotation" for k in self._joint_pos.tolist()
                 if self._node_of[k] in pose.animated["rotation"] and k not in have["rotation"]]
        for row, node in enumerate(self._fk_nodes.tolist()):
            r = rot[:, node]  # animated or not: the node's transform in the clip (see pose_from_animation)
            omega = unwrap_axis_angle(matrix_to_axis_angle(sk_r[node].T @ r))
            for a in range(3):
                i = int(self._fk_idx[row, a])
                if i < self.n_params:
                    out[:, i] = omega[:, a]
        for row, node in enumerate(self._tr_nodes.tolist()):
            t = tr[:, node]
            for a in range(3):
                i = int(self._tr_idx[row, a])
                if i < self.n_params:
                    out[:, i] = t[:, a] - sk_t[node, a]
        sk_s = self.skeleton.rest_scale.double().numpy()
        for row, k in enumerate(self._sc_nodes.tolist()):
            factor = pose.scale[:, order[k]] / sk_s[k] - 1.0
            for a in range(3):
                i = int(self._sc_idx[row, a])
                if i < self.n_params:
                    out[:, i] = torch.as_tensor(factor[:, a])
        for p, m in zip(self._morph_param.tolist(), self._morph_row.tolist()):
            node = self._morph_node[m]
            mn = next(x for x in self.model.mesh_nodes if x.node == node)
            out[:, p] = torch.tensor(pose.weights[node][:, mn.target_names.index(self.morph_names[m][1])])
        if warn and lost:
            errors.warn(f"{self.path}: animation channels the rig cannot represent were dropped: "
                        f"{', '.join(lost[:8])}{'...' if len(lost) > 8 else ''}")
        return torch.maximum(torch.minimum(out, self.upper.double()), self.lower.double()).to(self._dtype)

    def local_transforms(self, params) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Local rotations ``(B, N, 3, 3)``, translations ``(B, N, 3)`` and scales ``(B, N, 3)`` of every
        scene node (after IK), ordered like :attr:`node_indices`; used to write glTF animations."""
        p, _ = self.check_params(params)
        sk = self.skeleton
        rot, tr, _, pad = self._pose(p)
        for ik in self._iks:
            lin, wt = sk.forward_kinematics(rot, tr)
            rot = self._solve_ik(ik, rot, lin, wt, pad)
        factor = rot.norm(dim=-2)  # (B, N, 3): the scale factors folded in by _pose (positive)
        return rot / factor[..., None, :], tr, sk.rest_scale * factor

    def morph_weights(self, params) -> Dict[int, torch.Tensor]:
        """glTF mesh node index -> ``(B, M)`` morph weights for ``params``."""
        p, _ = self.check_params(params)
        out = {}
        for mn in self.model.mesh_nodes:
            if not mn.target_names:
                continue
            rows = [self.morph_names.index((self.model.names[mn.node], t)) for t in mn.target_names]
            w = self._morph_default_t.expand(p.shape[0], -1)
            if len(self._morph_param):
                w = w.index_copy(1, self._morph_row, p[:, self._morph_param])
            out[mn.node] = w[:, rows]
        return out

    @property
    def node_indices(self) -> List[int]:
        """glTF node index of each skeleton node (depth-first scene order)."""
        return list(self._node_of)


def save_animation(rig: Rig, path: PathLike, params, fps: float = 30.0, name: str = "retargeted",
                   keep_animations: bool = True) -> pathlib.Path:
    """Write the rig's model with ``params (F, P)`` as a new glTF animation (GLB).

    Every joint and every other node with a controller gets rotation, translation and scale channels
    (local, as the rig computes them after IK), every mesh with morph targets a weights channel;
    LINEAR samplers at ``fps``. Reading the file
    back and evaluating the animation gives the rig's vertices for ``params``.

    Raises:
        InputError: wrong parameter shape or non-finite values.
        OutputError: the file cannot be written.
    """
    from ..io.gltf import matrix_to_quat, write_animated_gltf

    p, _ = rig.check_params(params)
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise InputError(f"fps: expected a positive number, got {fps!r}")
    with torch.no_grad():
        rot, tr, sc = rig.local_transforms(p.double() if rig.dtype == torch.float64 else p)
        morph = rig.morph_weights(p)
    rot, tr, sc = rot.double().numpy(), tr.double().numpy(), sc.double().numpy()
    f = p.shape[0]
    times = np.arange(f) / float(fps)
    rotation, translation, scale = {}, {}, {}
    nodes = set(rig._joint_pos.tolist()) | set(rig._fk_nodes.tolist()) | set(rig._tr_nodes.tolist()) \
        | set(rig._sc_nodes.tolist())
    for k in sorted(nodes):
        node = rig._node_of[k]
        rotation[node] = matrix_to_quat(rot[:, k])
        translation[node] = tr[:, k]
        scale[node] = sc[:, k]
    weights = {node: w.double().numpy() for node, w in morph.items()}
    if f == 1:  # a sampler needs increasing times: hold the single pose for one frame
        times = np.array([0.0, 1.0 / fps])
        rotation, translation, scale, weights = ({k: np.repeat(v, 2, 0) for k, v in d.items()}
                                                 for d in (rotation, translation, scale, weights))
    return write_animated_gltf(rig.path, path, times, name=name, translation=translation, rotation=rotation,
                               scale=scale, weights=weights, keep_animations=keep_animations)


def load_rig(path: PathLike, controllers: Union[None, PathLike, dict, list] = None, *,
             dtype: torch.dtype = torch.float32) -> Rig:
    """Build a :class:`Rig` from a skinned glTF/GLB file and an optional controllers YAML.

    Args:
        path: the ``.glb``/``.gltf`` model.
        controllers: a controllers YAML file (or its parsed data); None gives the default rig, which
            represents every channel the file's animations drive: FK rotations for every joint
            (``JOINT.rx/ry/rz``), translation of the root joints (``ROOT.tx/ty/tz``) and of every joint
            an animation translates (``JOINT.tx/ty/tz``), scale of every joint an animation scales
            (``JOINT.sx/sy/sz``, a factor of the rest scale minus one), FK of animated non-joint
            ancestors, and morph weights of every mesh with morph targets.
        dtype: the rig's float type.

    Returns:
        The rig; ``rig.forward(params)`` maps ``(B, P)`` to vertices ``(B, V, 3)`` and joints ``(B, J, 3)``.

    Raises:
        InputError: the file is unreadable, has broken accessors or no skin.
        ConfigError: the controllers file has unknown keys, joints or targets (dotted paths).

    Example:
        >>> rig = load_rig("CesiumMan.glb")                          # doctest: +SKIP
        >>> out = rig.forward(rig.default_params())                  # doctest: +SKIP
        >>> out.vertices.shape, out.joints.shape                     # doctest: +SKIP
        (torch.Size([1, 3273, 3]), torch.Size([1, 19, 3]))
    """
    model = load_gltf(path)
    if not model.skins or not any(mn.skin is not None for mn in model.mesh_nodes):
        raise InputError(f"{path}: the model has no skinned mesh; a rig needs a glTF skin")
    specs = None
    source = "controllers"
    if controllers is not None:
        if isinstance(controllers, (str, pathlib.Path)):
            source = str(controllers)
            data = read_controllers_file(controllers)
        else:
            data = controllers
        joint_names = [model.names[j] for j in model.joint_nodes]
        jset = set(model.joint_nodes)
        parents = {}
        for j in model.joint_nodes:
            p = model.parents[j]
            parents[model.names[j]] = model.names[p] if p >= 0 and p in jset else None
        mesh_targets = {model.names[mn.node]: list(mn.target_names) for mn in model.mesh_nodes if mn.target_names}
        include_default, specs = parse_controllers(data, source, joint_names, mesh_targets, parents)
        return Rig(model, specs, dtype=dtype, source=source, include_default=include_default)
    return Rig(model, None, dtype=dtype, source=source)


def sample_animation(path: PathLike, animation: Union[None, int, str] = None, fps: float = 30.0, *,
                     rig: Optional[Rig] = None) -> Tuple[torch.Tensor, torch.Tensor]:
    """A glTF animation as parameters of the default rig, and the vertices they produce.

    Args:
        path: the ``.glb``/``.gltf`` model.
        animation: name or index (None: the first).
        fps: sampling rate; frames run from the first key to the last.
        rig: a rig of the same file to use instead of the default rig.

    Returns:
        ``params (F, P)`` and ``vertices (F, V, 3)`` (float32, file units).

    Raises:
        InputError: no such animation, no skin, broken file.

    Convention: file units, right-handed, y up.
    """
    rig = load_rig(path) if rig is None else rig
    params = rig.params_from_animation(animation, fps=fps)
    with torch.no_grad():
        verts = torch.cat([rig.forward(params[i:i + 64]).vertices for i in range(0, len(params), 64)])
    return params, verts
