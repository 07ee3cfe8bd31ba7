"""The first frame of a recovery: its parameters from the rig's defaults and overrides, and its solve.

Both rig pipelines (``rig_recovery``, ``rig_retarget``) hold frame 0 at parameters chosen here and,
when asked, solve them first from a start pose towards frame 0's desired mesh.
"""
from __future__ import annotations

import difflib
import math

import torch

from ..core.checks import as_tensor, check_finite
from ..core.errors import InputError
from .recovery import _OPT, RecoveryResult, recover_rig_params  # _OPT: the config's solver defaults

# the first frame lies a long way from its start (the rest pose): more iterations than a tracked frame
FIRST_FRAME_MIN_ITER = 300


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
    with the run's ``precondition`` and with ``"diagonal"``, the result with the smaller worst vertex
    error kept (the run's on a tie). Neither change of variables wins everywhere from the rest pose:
    the Gauss-Newton whitening is taken at the start, and on a straight chain, whose twist is
    degenerate there, it stalls at 2-4 % of the diagonal where the diagonal scaling reaches 0.01-0.25 %
    (the synthetic cylinder); on CesiumMan and RobotExpressive -> Casual Female the whitening lands
    closer (0.24 % against 0.44 % on CesiumMan's frame 0). One frame, so the second solve is cheap.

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
    frame0 = desired.reshape(1, *desired.shape[-2:]).to(start_mesh.dtype)
    options = dict(options, max_iter=max(max_iter, FIRST_FRAME_MIN_ITER))
    options.setdefault("progress", False)
    results = [recover_rig_params(rig, torch.cat([start_mesh, frame0]), start, precondition=p, **options)
               for p in dict.fromkeys((precondition, "diagonal"))]
    return min(results, key=lambda r: float(r.relative_error[1]))
