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
these gradients (deformation transfer's E1/E2 on the target onto itself, no E3 between pieces) and
the connected pieces (eyes, hair, the head sphere: the skin does not join them) are placed by
:func:`skin_placement` (the target skinned with the source's rotations, at the correspondence-based
transfer's centroid: the root's travel), each smaller piece where it hangs on the larger ones.

Why the blend alone still stretched (issue 13 item 5): the polar blend hands each triangle a
rotation, but rotations that change within one ring of triangles (Casual Female's weights switch
joint there) fit no mesh without stretch, and the least-squares mesh stretches across the joint
(p95 0.16 on Running, 2.8x the robot's). Only the triangles the target skins to several joints are
in question: those skinned to one joint alone (``rigid_triangles``) are one rigid segment of the
source's. With ``free`` given, ``SkinnedTransfer.solve`` keeps the segments' rotations and lets
the joint triangles take the rotations their neighbours allow, pulled towards the blend's:
as-rigid-as-possible (Sorkine and Alexa 2007) local/global rounds, each a polar decomposition per
free triangle and a back-substitution of the factor the solve already has (docs/transfer.md).
"""
from __future__ import annotations

import math
from typing import Dict, Optional, Union

import numpy as np
import torch

from ..core.checks import check_shape
from ..core.errors import InputError
from .correspondence import identity_correspondence
from .deformation_transfer import DeformationTransfer, TransferWeights
from .gradients import frames_np

ARAP_ITERATIONS = 30  # most local/global rounds per frame
ARAP_TOLERANCE = 1e-5  # ... stopping when no vertex moved more than this fraction of the diagonal
# weight of the blend's rotation in the local step. 0 (as rigid as possible) stretches least but fits the
# woman's LBS worse (Running worst vertex 3.6 %); 0.2 keeps Running's p95 at 1.5x the robot's, 0.3 does not
ARAP_PULL = 0.2
RIGID_WEIGHT = 0.999  # a triangle whose main joint holds this share of its skin weights is one segment's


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
    a_t = source_rotations(source_rig, source_params, target_rig, rotation)[:, target_rig._infl_nodes]  # (F, Gt, 3, 3)
    w = _smoothed_weights(target_rig, smooth)[target_rig.faces].mean(1)  # (Tt, Gt)
    g = torch.einsum("tg,fgij->ftij", w, a_t)
    if not polar:
        return g
    # a weighted mean of rotations shrinks (half of 0 and 90 degrees: cos 45 = 0.71, an edge 29 % short):
    # its rotation part (polar decomposition) turns the triangle without the candy-wrapper loss
    return _rotation_part(g)


def source_rotations(source_rig, source_params: torch.Tensor, target_rig,
                     rotation: Optional[torch.Tensor] = None) -> torch.Tensor:
    """``(F, Nt, 3, 3)`` per node of the target's skeleton: the world linear part, relative to the rest
    pose, of the source joint of its name (else of its nearest ancestor's the source names; none: the
    identity), in the target's axes (float64)."""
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
    cols = []
    for n in target_rig.skeleton.names:
        m = target_rig.skeleton.nearest_in(n, set(s_index))
        cols.append(s_index[m] if m is not None else -1)
    eye = torch.eye(3, dtype=torch.float64).expand(a.shape[0], 1, 3, 3)
    return torch.cat([a, eye], 1)[:, torch.as_tensor(cols)]            # -1: no source joint, the identity


def skin_placement(source_rig, source_params: torch.Tensor, target_rig, rotation: Optional[torch.Tensor] = None,
                   travel: Optional[torch.Tensor] = None) -> torch.Tensor:
    """``(F, Vt, 3)`` float64: the target's rest mesh skinned (LBS) with the source's joint rotations on the
    target's own skeleton (each joint placed by its parent's rotation of the rest bone), shifted per frame
    so its centroid is ``travel``'s ``(F, Vt, 3)`` (the transfer's meshes: the root's travel).

    What :meth:`SkinnedTransfer.solve` places the connected pieces by: the pieces' centroids taken from
    the transfer's meshes each slide on their own (Casual Female's head is some twenty pieces, skinned
    to ``Head`` alone, which the transfer moved 0.3-3.9 % of the diagonal against one another), a shape
    no joint rotation makes; skinned, all pieces of one joint move as one.
    """
    a = source_rotations(source_rig, source_params, target_rig, rotation)  # (F, N, 3, 3)
    sk = target_rig.skeleton
    with torch.no_grad():
        rot, tr, _, _ = target_rig._pose(target_rig.default_params()[None])
        joint = sk.forward_kinematics(rot, tr)[1][0].double()             # (N, 3) rest joint positions
        rest = target_rig.forward(target_rig.default_params()[None]).vertices[0].double()
    parents = sk.parents.tolist()
    depth = [0] * len(parents)
    for k in range(len(parents)):
        q = parents[k]
        while q >= 0:
            depth[k] += 1
            q = parents[q]
    moved = joint.expand(a.shape[0], -1, -1).clone()                     # (F, N, 3) posed joint positions
    for k in sorted(range(len(parents)), key=depth.__getitem__):
        q = parents[k]
        if q >= 0:
            moved[:, k] = moved[:, q] + a[:, q] @ (joint[k] - joint[q])
    nodes = target_rig._infl_nodes
    w = target_rig._weights.double()                                      # (V, G)
    # v' = sum_g w_vg (A_g (x_v - j_g) + j'_g)
    local = rest[None, :, None, :] - joint[nodes][None, None]            # (1, V, G, 3)
    # the weights folded into the local offsets first: a three-operand einsum contracts left to right
    # without opt_einsum and would build an (F, V, G, 3, 3) array (2.7 GB on Dance's 100 frames)
    out = (torch.einsum("vgj,fgij->fvi", w[..., None] * local[0], a[:, nodes])
           + torch.einsum("vg,fgi->fvi", w, moved[:, nodes]))
    if travel is not None:
        check_shape(travel, "travel", tuple(out.shape))
        out = out + (travel.double().mean(1) - out.mean(1))[:, None]
    return out


def _rotation_part(m):
    """The rotation closest to each ``(..., 3, 3)`` matrix (its polar factor, det +1), float64 numpy
    (a tensor in, a tensor out). Newton's iteration ``X <- (z X + (z X)^-T) / 2``, ``z = det(X)^(-1/3)``
    (Higham 1986) on the nine entries as arrays (a batched 3x3 SVD, torch's or numpy's, cost 20-50 ms
    per ARAP round on Casual Female's 1,600 joint triangles); the SVD only where the determinant is not
    positive or the iteration stalls."""
    is_tensor = isinstance(m, torch.Tensor)
    a = (m.detach().cpu().double().numpy() if is_tensor else np.asarray(m, dtype=np.float64))
    shape = a.shape
    flat = a.reshape(-1, 3, 3)
    x = np.ascontiguousarray(flat.transpose(1, 2, 0))  # (3, 3, n): x[i, j] is one entry of every matrix
    good = np.zeros(flat.shape[0], dtype=bool)
    for _ in range(30):
        c = np.empty_like(x)  # cofactors: det(X) X^-T
        c[0, 0] = x[1, 1] * x[2, 2] - x[1, 2] * x[2, 1]
        c[0, 1] = x[1, 2] * x[2, 0] - x[1, 0] * x[2, 2]
        c[0, 2] = x[1, 0] * x[2, 1] - x[1, 1] * x[2, 0]
        c[1, 0] = x[0, 2] * x[2, 1] - x[0, 1] * x[2, 2]
        c[1, 1] = x[0, 0] * x[2, 2] - x[0, 2] * x[2, 0]
        c[1, 2] = x[0, 1] * x[2, 0] - x[0, 0] * x[2, 1]
        c[2, 0] = x[0, 1] * x[1, 2] - x[0, 2] * x[1, 1]
        c[2, 1] = x[0, 2] * x[1, 0] - x[0, 0] * x[1, 2]
        c[2, 2] = x[0, 0] * x[1, 1] - x[0, 1] * x[1, 0]
        d = x[0, 0] * c[0, 0] + x[0, 1] * c[0, 1] + x[0, 2] * c[0, 2]
        ok = d > 1e-300
        d = np.where(ok, d, 1.0)
        z = np.cbrt(1.0 / d)
        new = 0.5 * (z * x + c / (d * z))
        step = np.abs(new - x).max(axis=(0, 1))
        x = np.where(ok, new, x)
        good = ok & (step < 1e-13)
        if good.all() or not (ok & ~good).any():
            break
    out = np.ascontiguousarray(x.transpose(2, 0, 1))
    rest = ~good  # not positive determinant, or not converged: through the SVD
    if rest.any():
        u, _, vt = np.linalg.svd(flat[rest])
        u[..., 2] *= np.sign(np.linalg.det(u @ vt))[:, None]
        out[rest] = u @ vt
    out = out.reshape(shape)
    return torch.from_numpy(out) if is_tensor else out


def triangle_pull(rig, joints: Dict[str, float], default: float = ARAP_PULL, smooth: int = 0) -> torch.Tensor:
    """``(T,)`` the ARAP pull of each triangle: its vertices' mean skin weights blending a pull per joint,
    ``joints`` (joint name or glob pattern -> pull) where one matches, ``default`` elsewhere, so the pull
    changes across a region's edge as the skin does. A higher pull near the blend's rotation gives the
    skin's own shape there (the chest and shoulders, which the rig's LBS must reach) without the stretch a
    higher pull everywhere brings (the knees: Running's stretch p95). ``smooth``: the skin weights smoothed
    as the blend's are (``skin_smooth``), so the pull's edges follow the blend's."""
    import fnmatch
    names = [rig.skeleton.names[int(k)] for k in rig._infl_nodes]
    per_joint = torch.full((len(names),), float(default), dtype=torch.float64)
    for pattern, value in joints.items():
        try:
            pull = float(value)
        except (TypeError, ValueError):
            pull = math.nan
        if isinstance(value, bool) or not (math.isfinite(pull) and pull >= 0):
            raise InputError(f"desired.skin_pull_joints: {pattern!r}: expected a pull >= 0 (a finite number), "
                             f"got {value!r}")
        # an exact name first (a name with "[" is no glob), then the pattern
        hit = [k for k, n in enumerate(names) if n == pattern] or \
            [k for k, n in enumerate(names) if fnmatch.fnmatchcase(n, pattern)]
        if not hit:
            raise InputError(f"desired.skin_pull_joints: {pattern!r} matches no joint that skins the target "
                             f"(joints look like {', '.join(names[:4])}...)")
        per_joint[hit] = pull
    w = _smoothed_weights(rig, smooth)[rig.faces.long()].mean(1)
    return (w / w.sum(1, keepdim=True).clamp_min(1e-12)) @ per_joint


PULL_LADDER = (1.0, 1.5, 2.0, 2.5, 3.0)  # the scales stretch_bounded_pull tries, in order


def stretch_bounded_pull(solve, stretch, joints: Dict[str, float], limit: float,
                         ladder=PULL_LADDER, default: float = ARAP_PULL, scaled=None):
    """The pulls of ``joints`` above ``default`` (those keeping the skin's shape; those below limit the
    stretch and stay) scaled up the ``ladder`` for as long as the meshes' stretch stays within ``limit``;
    ``scaled``: the keys of ``joints`` scaled (None or empty: every one above ``default``).

    Why: a higher chest pull lowers the recovered worst vertex (the desired chest is the skin's, which
    the rig reaches), but each clip's desired meshes take a different amount before they stretch
    (Running none, Dance much): the scale is chosen per clip from what the transfer knows before any
    recovery. ``solve(joints) -> meshes`` makes the meshes of one pull set (the caller reuses its
    factor and gradients); ``stretch(meshes) -> float`` measures them (e.g. the edge-stretch p95 over
    the source's). The first rung is always kept (the pulls as given), the ladder stops at the first
    rung over ``limit``.

    Returns:
        ``(meshes, scale, tried)``: the meshes of the largest scale within ``limit`` (the first rung's if
        none), that scale, and ``[(scale, stretch), ...]`` per rung solved.
    """
    if not ladder or float(ladder[0]) <= 0:
        raise InputError(f"stretch_bounded_pull: ladder must be positive scales, got {list(ladder)}")
    unknown = [k for k in (scaled or ()) if k not in joints]
    if unknown:
        raise InputError(f"desired.skin_pull_scaled: {unknown} are not keys of desired.skin_pull_joints "
                         f"({sorted(joints)})")
    up = set(scaled) if scaled else set(joints)
    best = None
    tried = []
    for scale in ladder:
        pulls = {k: (v * float(scale) if v > default and k in up else v) for k, v in joints.items()}
        meshes = solve(pulls)
        value = float(stretch(meshes))
        tried.append((float(scale), value))
        if best is not None and value > limit:
            break
        best = (meshes, float(scale))
        if value > limit:  # the pulls as given already stretch past the limit: nothing to scale
            break
    return best[0], best[1], tried


def rigid_triangles(rig, threshold: float = RIGID_WEIGHT) -> torch.Tensor:
    """``(T,)`` bool: the triangles ``rig`` skins to one joint alone (their vertices' mean weight of
    the main joint ``>= threshold``): one segment's, where a blend of rotations is that joint's."""
    w = rig._weights.double()[rig.faces.long()].mean(1)
    return w.max(1).values >= threshold


class SkinnedTransfer:
    """The target onto itself (identity correspondence, no temporal term, no E3 between pieces): meshes
    from per-triangle gradients, the pieces placed as a reference clip's (see :meth:`solve`)."""

    def __init__(self, target_reference, target_faces, weld_tolerance: float = 1e-6):
        ref = torch.as_tensor(target_reference).double()
        faces = torch.as_tensor(target_faces).long()
        # no E3 between pieces: each piece is placed whole (by ``placed``, e.g. skin_placement); E3's soft glue
        # bent Casual Female's head sphere towards the neck where the two joints turn apart (Dance: 3.9 % of
        # the diagonal), a shape the rig, which keeps them separate vertices, cannot make
        self.dt = DeformationTransfer(ref, faces, ref, faces, identity_correspondence(ref, faces),
                                      TransferWeights(w5=0.0), weld_tolerance=weld_tolerance, proximity=0.0,
                                      warn=False)
        # the transfer's source is this very mesh: its rest frames' inverses and degenerate-triangle mask
        # (such a triangle has no frame to invert and keeps its gradient) are the ones needed here
        self._ref_inv_np, self._ok = self.dt._src_frames_inv_np, self.dt._source_ok.numpy()
        self._faces_np = self.dt._source_faces_np
        self._diagonal = float((ref.max(0).values - ref.min(0).values).norm())
        self._anchors = self._piece_anchors(self.dt._welded(ref.numpy()))

    def _piece_anchors(self, rest: np.ndarray, k: int = 16):
        """Per connected piece, largest first: the ``k`` vertices of larger pieces nearest to it at rest
        (None for the largest), where it attaches."""
        from scipy.spatial import cKDTree
        group = self.dt._group
        order = np.argsort(-np.bincount(group, minlength=self.dt._ngroups), kind="stable")
        out, placed = [], np.zeros(len(group), dtype=bool)
        for i, g in enumerate(order):
            mine = np.nonzero(group == g)[0]
            if i > 0:
                cand = np.nonzero(placed)[0]
                dist, near = cKDTree(rest[cand]).query(rest[mine])
                nearest = cand[near[np.argsort(dist, kind="stable")]]
                _, first = np.unique(nearest, return_index=True)            # each vertex once, nearest first
                out.append((g, nearest[np.sort(first)][:k]))
            else:
                out.append((g, None))
            placed[mine] = True
        return out

    def _place(self, y: np.ndarray, placed: np.ndarray) -> np.ndarray:
        """``y (Vt, 3)`` with each piece shifted: the largest so its centroid is ``placed``'s, each other one
        so it keeps ``placed``'s offset from where it attaches to the larger pieces already placed (their
        vertices nearest to it at rest): a piece follows the mesh it hangs on, not a centroid of its own."""
        dt = self.dt
        yw, pw = dt._welded(y), dt._welded(placed)
        cy, cp = dt._centroids(yw), dt._centroids(pw)
        shift = cp - cy
        for g, anchors in self._anchors:
            if anchors is not None:
                off = (yw[anchors] + shift[dt._group[anchors]] - pw[anchors]).mean(0)
                shift[g] = cp[g] + off - cy[g]
        return y + shift[dt._group][dt._weld]

    def _arap(self, gradients: torch.Tensor, free: np.ndarray, iterations: int, pull) -> np.ndarray:
        """One frame: the free triangles' rotations re-fitted to the mesh up to ``iterations`` times,
        each the rotation ``R`` minimising ``|Q - R|^2 + pull |R - G|^2`` (``Q`` the mesh's gradient,
        ``G`` the given one): ``polar(Q + pull G)``; ``pull``: a number or ``(n_free, 1, 1)``."""
        dt = self.dt
        g = gradients.double().numpy().copy()
        g_t = torch.from_numpy(g)  # shares g's memory: the local step writes into what the solve reads
        given, faces, ref_inv = g[free], self._faces_np[free], self._ref_inv_np[free]
        y = dt.solve_frame(gradients=g_t).numpy()
        for _ in range(iterations):
            q = frames_np(y, faces) @ ref_inv
            g[free] = _rotation_part(q + pull * given)  # local step
            y_new = dt.solve_frame(gradients=g_t).numpy()  # global step: the same factor
            moved = float(np.sqrt(((y_new - y) ** 2).sum(1).max()))
            y = y_new
            if moved < ARAP_TOLERANCE * self._diagonal:
                break
        return y

    def solve(self, gradients: torch.Tensor, placed: torch.Tensor, free: Optional[torch.Tensor] = None,
              iterations: Optional[int] = None, pull: Union[None, float, torch.Tensor] = None) -> torch.Tensor:
        """``(F, Vt, 3)`` float64: per frame, the mesh of ``gradients (F, Tt, 3, 3)``, its pieces placed by
        ``placed (F, Vt, 3)`` (e.g. :func:`skin_placement`): the largest piece's centroid at ``placed``'s,
        every other piece at ``placed``'s offset from the larger pieces' vertices nearest to it at rest.

        Args:
            free: ``(Tt,)`` bool, the triangles whose rotation the mesh chooses (as-rigid-as-possible
                rounds, see the module doc; e.g. ``~rigid_triangles(rig)``); None: every gradient as given.
            iterations: local/global rounds with ``free`` (None: ``ARAP_ITERATIONS``).
            pull: the weight of the given rotation in the rounds' local step: a number, or ``(Tt,)`` one per
                triangle (:func:`triangle_pull`); None: ``ARAP_PULL``.
        """
        dt = self.dt
        iterations = ARAP_ITERATIONS if iterations is None else int(iterations)
        pull = ARAP_PULL if pull is None else pull
        out = np.empty(tuple(placed.shape))
        if free is not None:
            free = torch.as_tensor(free, dtype=torch.bool).numpy() & self._ok
            if np.ndim(pull) == 0:  # (a number, a numpy scalar, a 0-d tensor)
                pull = float(pull)
            else:
                pull = torch.as_tensor(pull, dtype=torch.float64).numpy()
                if pull.shape != free.shape:
                    raise InputError(f"pull: expected a number or one per triangle ({free.shape[0]}), got shape "
                                     f"{pull.shape}")
                pull = pull[free][:, None, None]
        for f in range(gradients.shape[0]):
            if free is not None and iterations > 0 and free.any():
                y = self._arap(gradients[f], free, iterations, pull)
            else:
                y = dt.solve_frame(gradients=gradients[f]).numpy()
            out[f] = self._place(y, placed[f].double().numpy())
        return torch.from_numpy(out)
