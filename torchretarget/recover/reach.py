"""What a rig can reach: the best worst-vertex error any parameters give against a desired mesh.

The recovery's fidelity figure is the worst vertex of the recovered mesh against the desired one, but
the recovery minimises the thesis's least-squares ``Em`` (plus bone lengths, smoothing and the
prior), not the worst vertex. Where the desired meshes hold a shape the rig's skinning cannot make,
no parameters bring every vertex within a target. :func:`rig_reach` bounds that per frame with every
parameter free (or only those of ``solve``: then the bounds hold over that subset, the others at the
start's values) and nothing but the vertices counted:

* ``least_squares``: the worst vertex at the least-squares fit (``Em`` alone, the recovery's
  objective without its other terms);
* ``minimax_upper``: the worst vertex at the fit of the ``p``-norm of the vertex distances (a smooth
  stand-in for the worst vertex), parameters the rig has, so the rig reaches at least this;
* ``minimax_lower``: that fit's ``(mean_v e_v^p)^(1/p)``, which no parameters can push the worst vertex
  below (``max_v e_v >= (mean_v e_v^p)^(1/p)`` for any parameters, and the fit minimises the right-hand
  side) as far as the local solve found the minimum.

All in units of the rig's bounding-box diagonal, as ``RecoveryResult.relative_error``.
"""
from __future__ import annotations

from typing import Dict, List, Optional, Sequence

import torch

from ..core.checks import as_tensor, check_shape
from ..core.errors import InputError


def _fit(rig, start: torch.Tensor, desired: torch.Tensor, power: float, max_iter: int, free=None) -> torch.Tensor:
    """Parameters (clamped to the bounds) minimising the ``power``-mean of vertex distances, from ``start``;
    ``free (S,)``: the indices that move (None: all), the others stay at ``start``."""
    lo, hi = rig.lower.to(start.dtype), rig.upper.to(start.dtype)
    unit = rig.diagonal / 100.0
    base = start.detach()
    idx = torch.arange(rig.n_params, device=start.device) if free is None else free
    lo, hi = lo[idx], hi[idx]
    p = base[idx].clone().requires_grad_(True)
    opt = torch.optim.LBFGS([p], max_iter=max_iter, line_search_fn="strong_wolfe", tolerance_change=1e-12,
                            tolerance_grad=1e-10, history_size=20)

    def closure():
        opt.zero_grad()
        full = base.index_copy(0, idx, torch.clamp(p, lo, hi))
        e2 = ((rig.forward(full[None]).vertices[0] - desired) / unit).pow(2).sum(-1)
        # the power mean of distances, as a root of the mean of e2^(power/2): scaled so it stays near 1
        # (clamped: at an exact fit the root's gradient is 0 / 0)
        loss = e2.double().pow(power / 2).mean().clamp_min(1e-300).pow(2.0 / power)
        loss.backward()
        return loss

    opt.step(closure)
    return base.index_copy(0, idx, torch.clamp(p.detach(), lo, hi))


def rig_reach(rig, desired, start, *, power: float = 32.0, max_iter: int = 300,
              solve: Optional[Sequence[str]] = None) -> List[Dict[str, float]]:
    """Per frame, what the rig reaches against ``desired`` with every parameter free (or those of ``solve``).

    Args:
        rig: a differentiable :class:`~torchretarget.rig.Rig`.
        desired: ``(F, V, 3)`` or ``(V, 3)`` desired meshes in the rig's vertex order.
        start: ``(F, P)`` or ``(P,)`` parameters to start each frame's fits from (e.g. the recovered ones).
        power: the norm standing in for the worst vertex (higher: closer to it, slower to solve).
        max_iter: LBFGS iterations per fit.
        solve: parameter names or patterns that move (``rig.resolve``); the others stay at ``start``
            (e.g. only what the source moves: how far can that alone go?). None: all.

    Returns:
        One dict per frame: ``start`` (the worst vertex at ``start``), ``least_squares``,
        ``minimax_upper``, ``minimax_lower`` (see the module), each over the rig's diagonal.

    Raises:
        InputError: shapes that do not match the rig, or ``power < 2``.
    """
    d = as_tensor(desired, "desired", dtype=rig.dtype)
    d = d[None] if d.dim() == 2 else d
    check_shape(d, "desired", ("F", rig.n_vertices, 3))
    s = as_tensor(start, "start", dtype=rig.dtype)
    s = s.expand(d.shape[0], -1) if s.dim() == 1 else s
    check_shape(s, "start", (d.shape[0], rig.n_params))
    if not power >= 2:
        raise InputError(f"power: expected a number >= 2, got {power!r}")
    diag = rig.diagonal
    if solve is not None and len(solve) == 0:  # (an empty list would silently free every parameter)
        raise InputError("solve: expected parameter names or patterns to free, or None for all, got none")
    free = rig.resolve(solve) if solve else None

    def errors(p, f):
        with torch.no_grad():
            return (rig.forward(p[None]).vertices[0] - d[f]).norm(dim=-1).double() / diag

    out = []
    for f in range(d.shape[0]):
        ls = _fit(rig, s[f], d[f], 2.0, max_iter, free)
        mm = _fit(rig, ls, d[f], power, max_iter, free)
        e = errors(mm, f)
        out.append({"start": float(errors(s[f], f).max()), "least_squares": float(errors(ls, f).max()),
                    "minimax_upper": float(e.max()), "minimax_lower": float(e.pow(power).mean().pow(1.0 / power)),
                    "minimax_mean": float(e.mean())})
    return out
