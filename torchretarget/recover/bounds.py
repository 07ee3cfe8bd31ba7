"""Bounds for an unconstrained optimiser: a smooth, identity-in-the-middle reparameterisation.

LBFGS has no bounds, and projecting its iterates breaks its curvature pairs. Instead each bounded
parameter ``p`` is a function of a free variable ``x``: ``p = x`` in the inner 80 % of ``[lo, hi]``,
and in the outer margins ``m = 0.1 (hi - lo)`` it saturates exponentially towards the bound
(``p = hi - m exp(-(x - (hi - m)) / m)``), continuous with its first derivative. Parameters thus
never leave their bounds, and well inside them the optimiser sees the parameter itself (no
distortion of the conditioning, unlike a sigmoid or tanh map). One-sided bounds use a margin of
one ``scale`` unit; unbounded parameters are the identity.
"""
from __future__ import annotations

import torch


class SoftBounds:
    """Map between free variables and bounded parameters, elementwise.

    Args:
        lower, upper: ``(P,)`` bounds (``-inf``/``inf`` allowed).
        scale: ``(P,)`` positive scales; the free variable is ``x / scale`` (unit-free for the optimiser).
        margin_scale: ``(P,)`` margin of one-sided bounds (default ``scale``).
    """

    def __init__(self, lower: torch.Tensor, upper: torch.Tensor, scale: torch.Tensor, margin_scale=None):
        self.lo, self.hi, self.scale = lower, upper, scale
        both = torch.isfinite(lower) & torch.isfinite(upper)
        ms = scale if margin_scale is None else margin_scale
        self.margin = torch.where(both, 0.1 * (upper - lower).nan_to_num(1.0, 1.0, 1.0), ms)
        self.has_lo, self.has_hi = torch.isfinite(lower), torch.isfinite(upper)
        self.lo_knee = torch.where(self.has_lo, lower + self.margin, torch.full_like(lower, -1e30))
        self.hi_knee = torch.where(self.has_hi, upper - self.margin, torch.full_like(upper, 1e30))

    def to_params(self, u: torch.Tensor) -> torch.Tensor:
        """Free variables ``(..., P)`` to parameters within the bounds."""
        x = u * self.scale
        m = self.margin
        above = (x - self.hi_knee).clamp_min(0.0)  # clamped so the unused branch cannot overflow
        below = (self.lo_knee - x).clamp_min(0.0)
        hi = torch.where(self.has_hi, self.hi, self.hi_knee)
        lo = torch.where(self.has_lo, self.lo, self.lo_knee)
        p = torch.where(x > self.hi_knee, hi - m * torch.exp(-above / m), x)
        return torch.where(x < self.lo_knee, lo + m * torch.exp(-below / m), p)

    def to_free(self, p: torch.Tensor, inset: float = 0.1) -> torch.Tensor:
        """Parameters ``(..., P)`` to free variables.

        Values closer to a bound than ``inset`` margins (1 % of the range by default) are moved to
        that distance first: deep in the saturated zone the gradient vanishes and a warm start
        there could never leave the bound again.
        """
        m = self.margin
        eps = inset * m
        lo = torch.where(self.has_lo, self.lo + eps, self.lo)
        hi = torch.where(self.has_hi, self.hi - eps, self.hi)
        p = torch.maximum(torch.minimum(p, hi), lo)
        x = p
        up = p > self.hi_knee
        x = torch.where(up, self.hi_knee - m * torch.log(((self.hi - p) / m).clamp_min(1e-30)), x)
        dn = p < self.lo_knee
        x = torch.where(dn, self.lo_knee + m * torch.log(((p - self.lo) / m).clamp_min(1e-30)), x)
        return x / self.scale
