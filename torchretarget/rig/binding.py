"""The skin binding of a :class:`~torchretarget.rig.rig.Rig`: bind poses, influences, weights, morph targets.

What :meth:`_Binding._bind` reads from a skinned glTF model, once, when the rig is built; nothing here
depends on the controllers (those are compiled after it, in :mod:`torchretarget.rig.compiler`), so
the binding rules live apart from the evaluation in :mod:`torchretarget.rig.rig`:

* **Rest pose = bind pose.** Joint rest transforms are rebuilt from the inverse bind matrices:
  ``world_bind(j) = mesh_world @ inverse(IBM_j)``, with ``mesh_world`` the world transform of the
  (first) mesh node using the skin, so that all-zero parameters reproduce the stored vertices
  (transformed by the mesh node's world transform, identity in most files). Many files store a
  node pose that is not the bind pose (RobotExpressive, Quaternius); their animations still play
  right because channels replace local transforms.
* **Skinned meshes ignore their node transform** (glTF rule): vertex = sum_j w_j W_j IBM_j v.
  Meshes without a skin follow their node's world transform (rigidly attached to the joint above).
* **Weights are normalised** per vertex when the rig is built (as three.js does for malformed
  files): real files store sums from 0.185 to 1.755, and unnormalised weights would shrink or
  inflate the bind pose.
* Vertices keep the file's order: mesh nodes in node order, their primitives in order, each
  primitive's vertices as stored (nothing welded).
"""
from __future__ import annotations

from typing import Dict, List, Optional, Tuple

import numpy as np
import torch

from ..core import errors
from ..io.gltf import GltfModel, trs_matrix
from .skeleton import Skeleton


class _Binding:
    """The part of :class:`~torchretarget.rig.rig.Rig` that binds the skin (a mixin: it sets the rig's attributes)."""

    def _bind(self, model: GltfModel) -> List[str]:
        """Set the skeleton in the bind pose, the influences, weights, morph deltas and the nodes that
        move the mesh from ``model``; returns the root joints' names."""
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
        return [self.joint_names[k] for k in range(self.n_joints) if joint_parent(joints_nodes[k]) is None]
