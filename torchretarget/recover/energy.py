"""The recovery energy of the thesis, equations (3.5)-(3.8), with the backward term of (3.12)-(3.13).

``E = Em + wu * Eu + ws * alpha * Es + wb * (1 - alpha) * Eb``

Normalisation: every length is measured in **percent of the rig's bind-pose bounding-box diagonal**
``d`` (``L = d / 100``), so that the weights mean the same for any mesh size, unit and resolution:

* ``Em = (1 / V) * sum_i ||(v_i - v~_i) / L||^2``: the mean squared vertex error, so a uniform 1 %
  error gives ``Em = 1`` whatever the vertex count or the file's units.
* ``Eu = sum_k ((l_k - l~_k) / L)^2`` over the rig's bones (parent-child joint pairs), with the
  reference lengths ``l~`` of the reference pose (the first frame by default).
* ``Es = sum_p ((g_p - g'_p) / s_p)^2`` with ``g'`` the previous frame's parameters and ``s_p`` the
  rig's ``param_scale``: 1 for radians, scale factors and morph weights, ``10 L`` (10 % of the
  diagonal, in the parent's units) for translations.
* ``Eb``: the same as ``Es`` against the next frame's parameters (used by keyframe refinement).

**The weights in these units.** The thesis's ``wu = 5000`` and ``ws = 0.01`` weigh an energy in the
units of its Maya models: ``Em`` summed over the ``V`` vertices in cm^2, bone lengths in cm, rotation
parameters in degrees, translations in cm. Dividing that energy by ``V L^2`` (``L`` in cm) leaves
its minimum where it is and turns its ``Em`` into ours, so the equivalent weights are

* rotations: ``ws = 0.01 (180 / pi)^2 / (V L^2) = 32.8 / (V L^2)``;
* translations (``s_p = 10 L``, i.e. ``10 L`` cm per unit): ``ws = 0.01 * 100 L^2 / (V L^2) = 1 / V``;
* bone lengths: ``wu = 5000 L^2 / (V L^2) = 5000 / V``.

For a production character 2 m across (``L = 2`` cm) with ``V = 10^4 .. 10^5`` vertices (the thesis
does not give its counts) the rotation weight is ``8e-4 .. 8e-5``; the translation weight is
``1e-4 .. 1e-5``, within a factor of 8 of it, so one ``ws`` serves both. The default ``ws = 5e-4``
(``V`` about 16 000) is the largest round value in that range at which every clip of every file in
``../shared/data/rigged`` is recovered within the issue-11 targets (at ``1e-3`` the minimum itself
lags behind Casual Female's Run: 0.11 % mean; see docs/rigs.md); the largest, because the temporal
term is also what settles the rigs' null spaces (a twist shared by two joints). ``wu`` stays 5000:
its equivalent ``5000 / V`` is already a stiff constraint, and the thesis means it as a hard one
(with the default glTF rigs ``Eu`` keeps only bones no parameter can stretch, so it is ~0 anyway).

Convention: vertices and joints ``(B, V, 3)``, ``(B, J, 3)`` in file units; parameters ``(B, P)``.
"""
from __future__ import annotations

from typing import Dict, Optional

import torch

from ..rig.rig import RigBase, RigOutput


class RecoveryEnergy:
    """Precomputed scales and reference bone lengths for one rig.

    Args:
        rig: a :class:`~torchretarget.rig.Rig` or :class:`~torchretarget.rig.BlackBoxRig`.
        reference_params: ``(P,)`` the pose whose bone lengths ``Eu`` preserves.
    """

    def __init__(self, rig: RigBase, reference_params: torch.Tensor):
        self.rig = rig
        self.length = rig.diagonal / 100.0
        self.pairs = rig.bone_pairs
        with torch.no_grad():
            ref = rig.forward(reference_params[None]).joints[0]
        self.ref_lengths = self.bone_lengths(ref[None])[0]
        self.scale = rig.param_scale.to(reference_params.dtype)

    def bone_lengths(self, joints: torch.Tensor) -> torch.Tensor:
        """``(B, K)`` bone lengths from joint positions ``(B, J, 3)``."""
        if len(self.pairs) == 0:
            return joints.new_zeros(joints.shape[0], 0)
        return (joints[:, self.pairs[:, 1]] - joints[:, self.pairs[:, 0]]).norm(dim=-1)

    def terms(self, out: RigOutput, params: torch.Tensor, desired: Optional[torch.Tensor],
              prev: Optional[torch.Tensor] = None, next: Optional[torch.Tensor] = None,
              em: Optional[torch.Tensor] = None) -> Dict[str, torch.Tensor]:
        """The energy terms, each ``(B,)``: ``Em``, ``Eu``, ``Es`` (0 without ``prev``), ``Eb`` (0 without ``next``).

        ``em`` may be given precomputed (e.g. by :class:`QuadraticVertexTerm`); then ``out.vertices``
        and ``desired`` are not used.
        """
        L = self.length
        if em is None:
            em = ((out.vertices - desired) / L).pow(2).sum(-1).mean(-1)
        eu = ((self.bone_lengths(out.joints) - self.ref_lengths) / L).pow(2).sum(-1)
        zero = em.new_zeros(em.shape)
        es = ((params - prev) / self.scale).pow(2).sum(-1) if prev is not None else zero
        eb = ((params - next) / self.scale).pow(2).sum(-1) if next is not None else zero
        return {"Em": em, "Eu": eu, "Es": es, "Eb": eb}

    def total(self, out: RigOutput, params: torch.Tensor, desired: Optional[torch.Tensor], *, wu: float, ws: float,
              prev: Optional[torch.Tensor] = None, next: Optional[torch.Tensor] = None, wb: Optional[float] = None,
              alpha: float = 1.0, em: Optional[torch.Tensor] = None) -> torch.Tensor:
        """``(B,)`` total energy ``Em + wu Eu + ws alpha Es + wb (1 - alpha) Eb`` (``wb`` defaults to ``ws``)."""
        t = self.terms(out, params, desired, prev, next, em=em)
        wb = ws if wb is None else wb
        return t["Em"] + wu * t["Eu"] + ws * alpha * t["Es"] + wb * (1.0 - alpha) * t["Eb"]


class QuadraticVertexTerm:
    """``Em`` without forming the vertices: linear blend skinning is linear in the skinning transforms.

    With ``X (V, 4G)`` the rig's LBS basis (weights times homogeneous rest positions) and ``M (4G, 3)``
    the stacked transforms, the vertices are ``X M``, so
    ``Em = (1 / (V L^2)) ||X M - D||^2 = tr(M^T Q M) - 2 tr(M^T B) + c`` with ``Q = X^T X / (V L^2)``
    computed once per rig and ``B = X^T D / (V L^2)``, ``c = ||D||^2 / (V L^2)`` once per frame. An
    evaluation then costs the forward kinematics and a ``4G x 4G`` product, whatever the vertex
    count. Evaluated in float64: the three terms cancel to the small residual.

    With per-vertex weights ``w (F, V)`` (:func:`reweighted`) the term is ``(1 / (V L^2)) sum_v w_fv
    |x_v M - d_fv|^2`` and ``Q`` is per frame, ``X^T diag(w_f) X``: ``(F, 4G, 4G)``.

    Args:
        basis: ``(V, 4G)`` from :meth:`torchretarget.rig.Rig.lbs_basis`.
        desired: ``(F, V, 3)`` desired vertices.
        length: the length unit ``L``.
        n_total: the vertex count ``V`` of the mean when the basis covers only part of the mesh.
        weights: ``(F, V)`` per-vertex weights of the squared errors; None: 1 (the thesis's ``Em``).
    """

    def __init__(self, basis: torch.Tensor, desired: torch.Tensor, length: float, n_total: Optional[int] = None,
                 weights: Optional[torch.Tensor] = None):
        x = basis.double()
        d = desired.double()
        norm = 1.0 / ((x.shape[0] if n_total is None else n_total) * length * length)
        if weights is None:
            self.q = (x.T @ x) * norm
            self.b = torch.einsum("vk,fvc->fkc", x, d) * norm
            self.c = d.pow(2).sum((1, 2)) * norm
        else:
            w = weights.double()
            # a few frames at a time: (frames, V, 4G) of weighted rows at once would be large
            self.q = torch.cat([torch.einsum("vk,fv,vl->fkl", x, w[i:i + 8], x) for i in range(0, w.shape[0], 8)]) \
                * norm
            self.b = torch.einsum("vk,fv,fvc->fkc", x, w, d) * norm
            self.c = (w[..., None] * d.pow(2)).sum((1, 2)) * norm

    def __call__(self, transforms: torch.Tensor, frames) -> torch.Tensor:
        """``(B,)`` ``Em`` for transforms ``(B, G, 3, 4)`` against desired frames ``frames`` (B indices or a slice)."""
        m = transforms.double().transpose(-1, -2).reshape(transforms.shape[0], -1, 3)
        qm = self.quadratic(frames) @ m
        return (m * qm).sum((1, 2)) - 2.0 * (m * self.b[frames]).sum((1, 2)) + self.c[frames]

    def quadratic(self, frames=None) -> torch.Tensor:
        """``Q``: ``(4G, 4G)``, or with weights ``(B, 4G, 4G)`` of ``frames`` (None: every frame's)."""
        if self.q.dim() == 2:
            return self.q
        return self.q if frames is None else self.q[frames]


class SkinnedVertexTerm:
    """``Em`` of a differentiable :class:`~torchretarget.rig.Rig` with parameters ``idx`` solved.

    Vertices that no solved morph weight moves go through :class:`QuadraticVertexTerm` (their rest
    positions are fixed); the few that solved morph targets move (a face) are skinned directly.

    Args:
        rig: the rig.
        first: ``(P,)`` parameters whose held morph weights define the fixed rest positions.
        idx: ``(S,)`` solved parameter indices.
        desired: ``(F, V, 3)``.
        length: the length unit ``L``.
        weights: ``(F, V)`` per-vertex weights of the squared errors (:func:`reweighted`); None: 1.
    """

    def __init__(self, rig, first: torch.Tensor, idx: torch.Tensor, desired: torch.Tensor, length: float,
                 weights: Optional[torch.Tensor] = None):
        self.rig, self.length = rig, length
        self.n = rig.n_vertices
        solved = set(idx.tolist())
        rows = [m for p, m in zip(rig._morph_param.tolist(), rig._morph_row.tolist()) if p in solved]
        moved = torch.zeros(self.n, dtype=torch.bool, device=rig.device)
        if rows:
            moved = rig._morph_deltas[rows].abs().sum((0, 2)) > 0
        self.moved = torch.nonzero(moved)[:, 0]
        still = torch.nonzero(~moved)[:, 0]
        self.quad = QuadraticVertexTerm(rig.lbs_basis(first)[still], desired[:, still], length, n_total=self.n,
                                        weights=None if weights is None else weights[:, still]) \
            if len(still) else None
        self.weights_moved_v = None if weights is None else weights[:, self.moved].double()
        if len(self.moved):
            self.desired_moved = desired[:, self.moved]
            self.rest_moved = rig.rest_vertices[self.moved]
            self.deltas_moved = rig._morph_deltas[:, self.moved]
            self.weights_moved = rig._weights[self.moved]

    def moved_vertices(self, transforms: torch.Tensor, morph: Optional[torch.Tensor]) -> torch.Tensor:
        """``(B, A, 3)`` skinned positions of the vertices solved morph targets move."""
        from ..rig.skinning import _lbs
        rest = self.rest_moved[None] + torch.einsum("bm,mvc->bvc", morph, self.deltas_moved)
        return _lbs(rest, self.weights_moved, transforms)

    def __call__(self, p: torch.Tensor, frames):
        """``(Em (B,), joints (B, J, 3))`` for parameters ``p (B, P)`` against desired ``frames``."""
        rot, tr, morph, pad = self.rig._pose(p)
        transforms, joints = self.rig._transforms(rot, tr, pad)
        em = self.quad(transforms, frames) if self.quad is not None else transforms.new_zeros(p.shape[0]).double()
        if len(self.moved):
            v = self.moved_vertices(transforms, morph)
            e2 = ((v - self.desired_moved[frames]) / self.length).pow(2).sum(-1).double()
            if self.weights_moved_v is not None:
                e2 = e2 * self.weights_moved_v[frames]
            em = em + e2.sum(-1) / self.n
        return em, joints

    def gauss_newton(self, st: torch.Tensor, h: torch.Tensor, frame: Optional[int] = None):
        """``(H_m (S, S), joints (S + 1, J, 3))`` of ``Em`` from a forward-difference stencil ``st`` (with
        weights: those of desired frame ``frame``; None: the first)."""
        rot, tr, morph, pad = self.rig._pose(st)
        transforms, joints = self.rig._transforms(rot, tr, pad)
        n_s = st.shape[0] - 1
        hd = h.double()
        h_m = torch.zeros(n_s, n_s, dtype=torch.float64, device=h.device)
        if self.quad is not None:
            m = transforms.double().transpose(-1, -2).reshape(n_s + 1, -1, 3)
            d = (m[1:] - m[:1]) / hd[:, None, None]  # (S, 4G, 3)
            q = self.quad.quadratic()
            q = q if q.dim() == 2 else q[frame or 0]
            h_m = h_m + torch.einsum("ikc,kl,jlc->ij", d, q, d)
        if len(self.moved):
            v = self.moved_vertices(transforms, morph).double()
            dv = (v[1:] - v[:1]) / hd[:, None, None] / self.length
            if self.weights_moved_v is not None:
                dv = dv * self.weights_moved_v[frame or 0].sqrt()[None, :, None]
            dv = dv.reshape(n_s, -1)
            h_m = h_m + dv @ dv.T / self.n
        return h_m, joints


REWEIGHT_GROWTH = 2.0  # per round, a vertex at twice the threshold weighs 2^2 = 4 times more
REWEIGHT_CAP = 1e3  # the largest weight: beyond it the quadratic form's terms cancel badly


def reweighted(errors: torch.Tensor, threshold: float, previous: Optional[torch.Tensor] = None) -> torch.Tensor:
    """``(F, V)`` per-vertex weights of ``Em`` for one reweighted least-squares round.

    The least-squares ``Em`` spends the worst vertex for the mean: a few vertices the rig cannot quite
    reach stay far off while thousands fit closely. Each round multiplies the weight of every vertex
    further than ``threshold`` by ``(e_v / threshold)^2`` (Lawson's rule for a minimax fit, on the
    vertices over the threshold only), so those are pulled in over the rounds while the others keep
    weight 1 and the mean barely moves. Cumulative: plain IRLS weights ``e^(p - 2)`` recomputed each
    round swing between vertices and never settle (tried: worst vertex 2.3 -> 3.8 % at ``p = 8``).

    Args:
        errors: ``(F, V)`` vertex distances of the last solve, in the unit of ``threshold``.
        threshold: the distance from which a vertex is weighted up (> 0).
        previous: ``(F, V)`` the last round's weights, or None (all 1).
    """
    w = (errors.double() / threshold).clamp_min(1.0).pow(REWEIGHT_GROWTH)
    if previous is not None:
        w = w * previous.double()
    return w.clamp_max(REWEIGHT_CAP)
