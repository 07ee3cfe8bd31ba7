"""Desired meshes from the source's joint rotations blended by the target's skin weights.

Why: RobotExpressive is rigid segments turning at joints, Casual Female's skin is continuous. Per-
triangle deformation transfer gives each target triangle the gradient of the source triangle it
corresponds to, so across a joint neighbouring target triangles get the two segments' rotations
and the least-squares mesh stretches between them (desired edge stretch p95 ~0.21, 3.8x the
source's, on arms, fists and lower legs). With two rigs whose joints share names, each target
triangle can instead get the blend ``sum_g w_tg A_g`` of the source's skinning matrices (linear
part) of the joints the target skins it to (``w_tg``: the target's skin weights, averaged over the
triangle's vertices; a target joint the source lacks takes its nearest named ancestor's): the
blend is smooth across joints where the target's weights are. The meshes are then solved from
these gradients (deformation transfer's E1/E2 on the target onto itself) and each connected piece
is placed where the correspondence-based transfer put it (its centroid), which keeps the root's
travel and the pieces (eyes, hair) the skin does not join.
"""
from __future__ import annotations

from typing import Optional

import numpy as np
import torch

from .correspondence import identity_correspondence
from .deformation_transfer import DeformationTransfer, TransferWeights


def _smoothed_weights(rig, iterations: int) -> torch.Tensor:
    """The rig's skin weights ``(V, G)``, each vertex averaged with its mesh neighbours ``iterations``
    times (half its own, half the neighbours' mean)."""
    w = rig._weights.double()
    if iterations <= 0:
        return w
    f = rig.faces.long()
    i = torch.cat([f[:, 0], f[:, 1], f[:, 2], f[:, 1], f[:, 2], f[:, 0]])
    j = torch.cat([f[:, 1], f[:, 2], f[:, 0], f[:, 0], f[:, 1], f[:, 2]])
    n = w.shape[0]
    adj = torch.sparse_coo_tensor(torch.stack([i, j]), torch.ones(len(i), dtype=torch.float64), (n, n)).coalesce()
    adj = torch.sparse_coo_tensor(adj.indices(), torch.ones_like(adj.values()), (n, n))
    deg = torch.sparse.sum(adj, 1).to_dense().clamp_min(1.0)[:, None]
    for _ in range(iterations):
        w = 0.5 * w + 0.5 * torch.sparse.mm(adj, w) / deg
    return w


def skin_gradients(source_rig, source_params: torch.Tensor, target_rig, rotation: Optional[torch.Tensor] = None,
                   polar: bool = True, smooth: int = 0) -> torch.Tensor:
    """``(F, Tt, 3, 3)`` per target triangle: the source's skinning matrices blended by the target's
    skin weights (float64).

    Args:
        source_rig: the source :class:`~torchretarget.rig.Rig`. source_params: ``(F, Ps)`` its clip.
        target_rig: the target rig (its skin weights and faces).
        rotation: ``(3, 3)`` source-to-target axes (the correspondence's similarity rotation).
        polar: each triangle's blend replaced by its rotation part (no shrink where joints mix).
        smooth: iterations of neighbour averaging of the target's skin weights first (a rig whose
            weights switch joints within one ring of triangles bends there in one crease).
    """
    def world(params):  # every skeleton node's world linear part (the joints that skin no vertex too)
        rot, tr, _, _ = source_rig._pose(params)
        return source_rig.skeleton.forward_kinematics(rot, tr)[0].double()

    with torch.no_grad():
        lin = torch.cat([world(source_params[i:i + 64]) for i in range(0, source_params.shape[0], 64)])
        rest = world(source_rig.default_params()[None])[0]
    # relative to the rest pose: the scale a file's nodes carry (RobotExpressive: 100) cancels
    a = lin @ torch.linalg.inv(rest)                                    # (F, N, 3, 3)
    if rotation is not None:
        r = rotation.double()
        a = r @ a @ r.T
    s_index = {n: i for i, n in enumerate(source_rig.skeleton.names)}
    t_names = [target_rig.skeleton.names[int(n)] for n in target_rig._infl_nodes.tolist()]
    cols = []
    for n in t_names:
        m = target_rig.skeleton.nearest_in(n, set(s_index))
        cols.append(s_index[m] if m is not None else -1)
    eye = torch.eye(3, dtype=torch.float64).expand(a.shape[0], 1, 3, 3)
    a = torch.cat([a, eye], 1)                                          # -1: no source joint, the identity
    a_t = a[:, torch.as_tensor(cols)]                                   # (F, Gt, 3, 3)
    w = _smoothed_weights(target_rig, smooth)[target_rig.faces].mean(1)  # (Tt, Gt)
    g = torch.einsum("tg,fgij->ftij", w, a_t)
    if not polar:
        return g
    # a weighted mean of rotations shrinks (half of 0 and 90 degrees: cos 45 = 0.71, an edge 29 % short):
    # its rotation part (polar decomposition) turns the triangle without the candy-wrapper loss
    u, _, vt = torch.linalg.svd(g)
    d = torch.det(u @ vt)
    u = torch.cat([u[..., :2], u[..., 2:] * d[..., None, None]], -1)
    return u @ vt


class SkinnedTransfer:
    """The target onto itself (identity correspondence, no temporal term): meshes from per-triangle
    gradients, each connected piece's centroid placed as a reference clip's."""

    def __init__(self, target_reference, target_faces, weld_tolerance: float = 1e-6):
        ref = torch.as_tensor(target_reference).double()
        self.dt = DeformationTransfer(ref, target_faces, ref, target_faces, identity_correspondence(ref, target_faces),
                                      TransferWeights(w5=0.0), weld_tolerance=weld_tolerance, warn=False)

    def solve(self, gradients: torch.Tensor, placed: torch.Tensor) -> torch.Tensor:
        """``(F, Vt, 3)`` float64: per frame, the mesh of ``gradients (F, Tt, 3, 3)`` with each connected
        piece's centroid at that of ``placed (F, Vt, 3)``."""
        dt = self.dt
        out = np.empty(tuple(placed.shape))
        for f in range(gradients.shape[0]):
            y = dt.solve_frame(gradients=gradients[f]).numpy()
            shift = dt._centroids(dt._welded(placed[f].double().numpy())) - dt._centroids(dt._welded(y))
            out[f] = y + shift[dt._group][dt._weld]
        return torch.from_numpy(out)
