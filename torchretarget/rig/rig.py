"""The differentiable rig: parameters ``(B, P)`` to vertices ``(B, V, 3)`` and joints ``(B, J, 3)``.

Built from a skinned glTF model and a list of controllers (see :mod:`torchretarget.rig.controllers`)
by :func:`load_rig`. This module holds the :class:`RigBase` interface and the evaluation
(:class:`Rig`'s forward pass, skinning transforms, local transforms and morph weights for export);
the ideas that stand apart live in modules of their own, mixed into :class:`Rig`:

* :mod:`torchretarget.rig.binding`: the skin binding. **Rest pose = bind pose** (rebuilt from the
  inverse bind matrices), skinned meshes ignore their node transform, weights are normalised,
  vertices keep the file's order;
* :mod:`torchretarget.rig.compiler`: controller specs compiled into parameters and index tables;
* :mod:`torchretarget.rig.ik`: two-bone IK (rest pole, analytic solve);
* :mod:`torchretarget.rig.animation`: glTF clips to parameters and back (:func:`sample_animation`,
  :func:`save_animation`, still importable from here).

What the rig does, and why:

* **The default rig represents every channel the file's animations drive** (FK of every joint,
  translations and scales wherever a clip moves them off the bind pose, morph weights), so
  ``sample_animation`` reproduces what a glTF viewer plays; channels on nodes that move no vertex
  are ignored. Scale parameters ride in the local "rotation" (``R diag(1 + s)``), so forward
  kinematics and the recovery's energy need no scale input.

Convention: file units, right-handed, y up (glTF); rotation parameters in radians.
"""
from __future__ import annotations

import fnmatch
import pathlib
from typing import Dict, List, NamedTuple, Optional, Sequence, Tuple, Union

import numpy as np
import torch

from ..core.checks import as_tensor, check_finite
from ..core.errors import InputError
from ..io.gltf import GltfModel, load_gltf
from .animation import _AnimationIO, sample_animation, save_animation
from .binding import _Binding
from .compiler import _ControllerCompiler
from .controllers import default_specs, merge_specs, parse_controllers, read_controllers_file
from .ik import solve_ik
from .rotations import axis_angle_to_matrix
from .skinning import _lbs

__all__ = ["Rig", "RigBase", "RigOutput", "load_rig", "sample_animation", "save_animation"]

PathLike = Union[str, pathlib.Path]


def _moved(v, device: Optional[torch.device], dtype: Optional[torch.dtype]):
    """``v`` with its tensors (also inside lists and tuples) on ``device``, floating ones cast to ``dtype``."""
    if isinstance(v, torch.Tensor):
        return v.to(device=v.device if device is None else device,
                    dtype=dtype if dtype is not None and v.is_floating_point() else v.dtype)
    if isinstance(v, list):
        return [_moved(x, device, dtype) for x in v]
    if isinstance(v, tuple) and not hasattr(v, "_fields"):
        return tuple(_moved(x, device, dtype) for x in v)
    return v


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

    @property
    def device(self) -> torch.device:
        """Where the rig's tensors are (:meth:`Rig.to` moves them); the recovery allocates there."""
        return self._default.device

    def __call__(self, params, **kwargs) -> RigOutput:
        return self.forward(params, **kwargs)

    def check_params(self, params, name: str = "params") -> Tuple[torch.Tensor, bool]:
        """``(B, P)`` tensor of the rig's dtype from ``(P,)`` or ``(B, P)``; says whether it was unbatched."""
        t = as_tensor(params, name, dtype=self._default.dtype, device=self._default.device)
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
            return torch.arange(self.n_params, device=self._default.device)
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
        return torch.as_tensor(sorted(set(picked)), dtype=torch.long, device=self._default.device)


class Rig(_Binding, _ControllerCompiler, _AnimationIO, RigBase):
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
        roots = self._bind(model)
        f64 = torch.float64

        # bounding-box diagonal of the bind pose: the length unit of the recovery's energies
        self._dtype = f64
        self._iks = []
        bind = self._evaluate_local(self.skeleton.rest_rotation[None], self.skeleton.rest_translation[None],
                                    torch.tensor([self._morph_defaults], dtype=f64).reshape(1, -1))
        v = bind.vertices[0]
        self.diagonal = float((v.max(0).values - v.min(0).values).norm())
        if not self.diagonal > 0:
            raise InputError(f"{model.path}: the bind pose has a zero-size bounding box")
        if specs is None or include_default:
            driven = self.driven_channels(range(len(model.animations)))
            names_of = lambda ks: [self.skeleton.names[k] for k in ks]  # noqa: E731
            base = default_specs(self.joint_names, roots, self.mesh_targets, translated=names_of(driven["translation"]),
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
                    s = float(np.cbrt(abs(np.linalg.det(self._world_bind[self._node_of[parent]][:3, :3]))))
                # 10 % of the diagonal: a radian of a limb moves its vertices about that much, so the
                # temporal term weighs translations and rotations alike (1 % made it lag 2-3x behind
                # clips that translate joints: CesiumMan's walk 0.21 % -> 0.06 % worst frame)
                scale.append(self.diagonal / 10.0 / max(s, 1e-12))
            else:
                scale.append(1.0)
        self.param_scale = torch.tensor(scale, dtype=f64)
        self.to(dtype=dtype)

    def to(self, *args, device=None, dtype: Optional[torch.dtype] = None) -> "Rig":
        """Move the rig's tensors to ``device`` and cast its floating ones to ``dtype`` (float32 is fast; float64
        for gradient checks), in place, and return the rig: ``torch.nn.Module.to``'s semantics
        (``rig.to(torch.float64)``, ``rig.to("cuda")``, ``rig.to("cuda", torch.float32)``).

        Its index tensors move with it; :meth:`forward` then runs on ``device`` (parameters given elsewhere
        are moved there). Building it from a glTF and exporting an animation stay on the CPU (numpy).
        """
        for a in args:
            if isinstance(a, torch.dtype):
                dtype = a
            else:
                device = a
        if dtype is not None and not dtype.is_floating_point:
            raise InputError(f"dtype: expected a floating dtype for the rig's tensors, got {dtype}")
        device = None if device is None else torch.device(device)
        for obj in (self, self.skeleton, *getattr(self, "_iks", [])):
            for k, v in list(vars(obj).items()):
                if k != "model":
                    setattr(obj, k, _moved(v, device, dtype))
        if dtype is not None:
            self._dtype = dtype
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
            rot = solve_ik(ik, rot, lin, wt, pad, sk.rest_scale)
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

    def local_transforms(self, params) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Local rotations ``(B, N, 3, 3)``, translations ``(B, N, 3)`` and scales ``(B, N, 3)`` of every
        scene node (after IK), ordered like :attr:`node_indices`; used to write glTF animations."""
        p, _ = self.check_params(params)
        sk = self.skeleton
        rot, tr, _, pad = self._pose(p)
        for ik in self._iks:
            lin, wt = sk.forward_kinematics(rot, tr)
            rot = solve_ik(ik, rot, lin, wt, pad, sk.rest_scale)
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


