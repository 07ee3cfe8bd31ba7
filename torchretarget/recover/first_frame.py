"""The first frame of a recovery: its parameters from the rig's defaults and overrides, and its solve.

Both rig pipelines (``rig_recovery``, ``rig_retarget``) hold frame 0 at parameters chosen here and,
when asked, solve them first from a start pose towards frame 0's desired mesh.
"""
from __future__ import annotations

import difflib
import math
from typing import Optional

import torch

from ..core.checks import as_tensor, check_finite
from ..core.errors import InputError
from .recovery import _OPT, RecoveryResult, recover_rig_params  # _OPT: the config's solver defaults

# the first frame lies a long way from its start (the rest pose): more iterations than a tracked frame
FIRST_FRAME_MIN_ITER = 300
# the diagonal solve's probe: on the synthetic cylinder it converges in 21-26 iterations
FIRST_FRAME_PROBE_ITER = 50


def first_frame_params(rig, values=None, *, start=None, where: str = "first_params") -> torch.Tensor:
    """The first-frame parameters ``(P,)``.

    Args:
        rig: the rig.
        values: None (``start`` as it is), ``{name: value}`` overriding ``start``, or a full ``(P,)`` vector.
        start: ``(P,)`` the parameters the overrides apply to (None: the rig's defaults, its rest pose).
        where: name of the argument or config key, for messages.

    Raises:
        InputError: an unknown parameter name (the closest names are suggested), a missing (null)
            or non-finite value, a vector of the wrong length, a value outside its bounds.
    """
    first = rig.default_params() if start is None else start.detach().clone().to(rig.default_params().dtype)
    if values is None:
        pass
    elif isinstance(values, dict):
        index = {n: i for i, n in enumerate(rig.param_names)}
        for name, value in values.items():
            if name not in index:
                near = difflib.get_close_matches(str(name), rig.param_names, n=3)
                hint = f"; did you mean {', '.join(near)}?" if near else \
                    f"; parameters look like {', '.join(rig.param_names[:4])}..."
                raise InputError(f"{where}.{name}: the rig has no parameter of that name{hint}")
            if value is None:
                raise InputError(f"{where}.{name}: value is missing (null); expected a number")
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise InputError(f"{where}.{name}: expected a finite number, got {value!r}")
            first[index[name]] = float(value)
    else:
        t = as_tensor(values, where, dtype=first.dtype).reshape(-1) if not isinstance(values, torch.Tensor) \
            else values.to(first.dtype).reshape(-1)
        if t.shape[0] != rig.n_params:
            raise InputError(f"{where}: expected {rig.n_params} values (the rig's parameters) or a "
                             f"{{name: value}} mapping, got {t.shape[0]} values")
        check_finite(t, where)
        first = t.clone()
    bad = torch.nonzero((first < rig.lower - 1e-6) | (first > rig.upper + 1e-6)).flatten()
    if bad.numel():
        i = int(bad[0])
        raise InputError(f"{where}.{rig.param_names[i]}: {float(first[i]):.6g} is outside its bounds "
                         f"[{float(rig.lower[i]):.6g}, {float(rig.upper[i]):.6g}]")
    return first


def solve_first_frame(rig, start: torch.Tensor, desired: torch.Tensor, *, max_iter: int = _OPT.max_iter,
                      precondition: str = _OPT.precondition, **options) -> RecoveryResult:
    """Recover frame 0 from ``start``: the clip ``[rig(start), desired]`` solved, frame 0 held at ``start``.

    The one rule for a first-frame solve: at least :data:`FIRST_FRAME_MIN_ITER` iterations, solved
    with the run's ``precondition``, and with ``"diagonal"`` where that can win; the result with the
    smaller worst vertex error kept (the run's on a tie). Neither change of variables wins everywhere
    from the rest pose: the Gauss-Newton whitening is taken at the start, and on a straight chain it
    can fall into another basin within 10-20 iterations (the synthetic cylinder: 1-5 % of the diagonal
    where the diagonal scaling reaches 0.01-1 % in 25), while on CesiumMan and RobotExpressive ->
    Casual Female it lands closer (every one of the six clips: 3.3-4.0 % against 3.8-4.8 %, lower
    energy). The diagonal solve therefore first runs :data:`FIRST_FRAME_PROBE_ITER` iterations; it
    is carried on only where it is already the better one by then (where it converged by then, that
    is its result). The diagonal cost 7-15 s of Running's 16-27 s first frame.

    Args:
        rig: the rig. start: ``(P,)`` the start parameters. desired: ``(V, 3)`` or ``(1, V, 3)`` frame 0's mesh.
        max_iter: the run's iteration limit (raised to the minimum above).
        precondition: the run's preconditioner (see :func:`recover_rig_params`).
        options: further keyword arguments of :func:`recover_rig_params`.

    Returns:
        The two-frame :class:`RecoveryResult`; ``.params[1]`` are the solved first-frame parameters.
    """
    with torch.no_grad():
        start_mesh = rig.forward(start).vertices
    frames = torch.cat([start_mesh, desired.reshape(1, *desired.shape[-2:]).to(start_mesh.dtype)])
    options = dict(options, max_iter=max(max_iter, FIRST_FRAME_MIN_ITER))
    options.setdefault("progress", False)
    best = recover_rig_params(rig, frames, start, precondition=precondition, **options)
    if precondition == "diagonal":
        return best
    probe = recover_rig_params(rig, frames, start, precondition="diagonal",
                               **dict(options, max_iter=min(FIRST_FRAME_PROBE_ITER, options["max_iter"])))
    if float(probe.relative_error[1]) >= float(best.relative_error[1]):
        return best  # still behind after the probe's iterations: on the six clips it stayed behind at 300
    if int(probe.iterations[1]) >= FIRST_FRAME_PROBE_ITER:  # not converged yet: the full diagonal solve
        probe = recover_rig_params(rig, frames, start, precondition="diagonal", **options)
    return probe if float(probe.relative_error[1]) < float(best.relative_error[1]) else best

def settle_first_frame(rig, first: torch.Tensor, desired: torch.Tensor, *, second: Optional[torch.Tensor] = None,
                       prior_targets=None, max_iter: int = _OPT.max_iter, **options) -> torch.Tensor:
    """Frame 0 solved again from frame 1's parameters, pulled towards them (Es) as any frame is
    towards its neighbour, so that the curves have no step between frames 0 and 1.

    A first frame solved on its own (from the rest pose) sits elsewhere along a near null space than
    frame 1 puts it (Running: ``Neck.rx`` and ``Head.rx`` share the head's pitch; its first solve
    lands at -1.13, the clip's frame 1 near -0.74). Before the clip (``second`` None) frame 1 is
    first recovered alone from ``first`` (what the clip's sequential pass does); after it, ``second``
    is the clip's own frame 1, and only frame 0 changes. Repeating the pair of solves does not
    converge: the two walk together along the null space (Running, 4 rounds: ``Torso.rx`` 0.19 ->
    0.37, worst vertex 2.95 -> 3.01 %).

    Args:
        rig: the rig. first: ``(P,)`` frame 0's parameters (the first-frame solve's).
        desired: ``(>= 2, V, 3)``: frames 0 and 1's desired meshes.
        second: ``(P,)`` frame 1's parameters, or None (solved from ``first``).
        prior_targets: None (the prior pulls towards the start), or ``f(base, frames) -> (2, P)``: the
            prior's targets of a two-frame solve whose held frame is ``base`` at the clip's frame
            ``frames[0]`` and whose solved frame is the clip's ``frames[1]``.
        max_iter: the run's iteration limit (frame 0's solve: at least :data:`FIRST_FRAME_MIN_ITER`).
        options: further keyword arguments of :func:`recover_rig_params` (the clip's).

    Returns:
        ``(P,)`` frame 0's parameters.
    """
    if desired.dim() != 3 or desired.shape[0] < 2:
        raise InputError(f"desired: expected (>= 2, V, 3) meshes (frames 0 and 1), got {tuple(desired.shape)}")
    options = dict(options, progress=False)
    if second is None:
        at = None if prior_targets is None else prior_targets(first, [0, 1])
        second = recover_rig_params(rig, desired[:2], first, prior_params=at, max_iter=max_iter, **options).params[1]
    with torch.no_grad():
        m1 = rig.forward(second).vertices
    at = None if prior_targets is None else prior_targets(second, [1, 0])
    return recover_rig_params(rig, torch.cat([m1, desired[:1]]), second, prior_params=at,
                              max_iter=max(max_iter, FIRST_FRAME_MIN_ITER), **options).params[1].clone()
