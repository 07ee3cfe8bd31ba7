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


def _ancestor(rig, name: str, names: set) -> Optional[str]:
    sk = rig.skeleton
    parents = [int(p) for p in (sk.parents.tolist() if hasattr(sk.parents, "tolist") else sk.parents)]
    k = list(sk.names).index(name)
    while k >= 0:
        if sk.names[k] in names:
            return sk.names[k]
        k = parents[k]
    return None


def skin_gradients(source_rig, source_params: torch.Tensor, target_rig, rotation: Optional[torch.Tensor] = None
                   ) -> torch.Tensor:
    """``(F, Tt, 3, 3)`` per target triangle: the source's skinning matrices blended by the target's
    skin weights (float64).

    Args:
        source_rig: the source :class:`~torchretarget.rig.Rig`. source_params: ``(F, Ps)`` its clip.
        target_rig: the target rig (its skin weights and faces).
        rotation: ``(3, 3)`` source-to-target axes (the correspondence's similarity rotation).
    """
    with torch.no_grad():
        tr = torch.cat([source_rig.skin_transforms(source_params[i:i + 64])[0]
                        for i in range(0, source_params.shape[0], 64)]).double()
        rest = source_rig.skin_transforms(source_rig.default_params()[None])[0].double()
    # relative to the rest pose: the scale a file's nodes carry (RobotExpressive: 100) cancels
    a = tr[..., :3] @ torch.linalg.inv(rest[..., :3])                   # (F, Gs, 3, 3)
    if rotation is not None:
        r = rotation.double()
        a = r @ a @ r.T
    s_names = [source_rig.skeleton.names[int(n)] for n in source_rig._infl_nodes.tolist()]
    s_index = {n: i for i, n in enumerate(s_names)}
    t_names = [target_rig.skeleton.names[int(n)] for n in target_rig._infl_nodes.tolist()]
    cols = []
    for n in t_names:
        m = _ancestor(target_rig, n, set(s_index))
        cols.append(s_index[m] if m is not None else -1)
    eye = torch.eye(3, dtype=torch.float64).expand(a.shape[0], 1, 3, 3)
    a = torch.cat([a, eye], 1)                                          # -1: no source joint, the identity
    a_t = a[:, torch.as_tensor(cols)]                                   # (F, Gt, 3, 3)
    w = target_rig._weights.double()[target_rig.faces].mean(1)          # (Tt, Gt)
    return torch.einsum("tg,fgij->ftij", w, a_t)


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
