"""Animation import and export of a :class:`~torchretarget.rig.rig.Rig`: glTF clips to parameters and back.

Import: :meth:`_AnimationIO.driven_channels` (which channels a file's clips move, so the default rig
represents them), :meth:`_AnimationIO.pose_from_animation` (a clip evaluated exactly, every channel)
and :meth:`_AnimationIO.params_from_animation` (a clip as the rig's parameters), and
:func:`sample_animation`. Export: :func:`save_animation` writes parameters as a new glTF clip. Apart
from the rig's evaluation because they translate between glTF channels and parameters; the rig's
forward pass never reads a clip.
"""
from __future__ import annotations

import math
import pathlib
from typing import TYPE_CHECKING, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
import torch

from ..core import errors
from ..core.errors import InputError
from ..io.gltf import matrix_to_quat, quat_to_matrix, sample_pose, write_animated_gltf
from .rotations import matrix_to_axis_angle, unwrap_axis_angle

if TYPE_CHECKING:
    from .rig import Rig, RigOutput

PathLike = Union[str, pathlib.Path]


class _AnimationIO:
    """The part of :class:`~torchretarget.rig.rig.Rig` that reads the model's glTF clips (a mixin)."""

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
    if rig is None:
        from .rig import load_rig  # rig.py builds Rig from this module's mixin

        rig = load_rig(path)
    params = rig.params_from_animation(animation, fps=fps)
    with torch.no_grad():
        verts = torch.cat([rig.forward(params[i:i + 64]).vertices for i in range(0, len(params), 64)])
    return params, verts
