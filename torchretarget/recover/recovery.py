"""Rig parameter recovery (thesis section 3.2): the rig parameters that reproduce desired meshes.

Per frame, ``gamma_f = argmin Em + wu Eu + ws Es`` (see :mod:`torchretarget.recover.energy` for the
terms and their normalisation), solved with torch's LBFGS and a strong-Wolfe line search, warm
started from the previous frame's solution (extrapolated at constant velocity by default); the
first frame's parameters are given. Bounds are kept by the smooth reparameterisation of
:mod:`torchretarget.recover.bounds`. ``mode="clip"`` solves all frames together (the temporal terms
couple them), starting from the per-frame solution.

Two things make it fast without changing the minimum:

* LBFGS runs in whitened variables ``z = z0 + T u`` with ``T^T H T = I`` for the Gauss-Newton
  matrix ``H`` of the frame's energy at the warm start (one batched rig evaluation of the stencil
  per frame). The thesis's BFGS would have to learn this curvature from gradients; given it, LBFGS
  converges in about five evaluations instead of thirty to sixty.
* For the differentiable rig, ``Em`` is evaluated from the skinning transforms through the
  precomputed quadratic form of :class:`~torchretarget.recover.energy.QuadraticVertexTerm`: an
  evaluation costs forward kinematics, not ``V`` vertices (only vertices that solved morph
  targets move are skinned explicitly, see :class:`~torchretarget.recover.energy.SkinnedVertexTerm`).
"""
from __future__ import annotations

import math
import time
from typing import NamedTuple, Optional, Sequence

import torch

from ..config.rig_recovery import RecoveryOptions
from ..config.rig_retarget import RetargetRecoveryOptions
from ..core.checks import as_tensor, check_finite, check_shape
from ..core.errors import InputError
from ..rig.rig import RigBase, RigOutput
from .bounds import SoftBounds
from .energy import RecoveryEnergy, SkinnedVertexTerm, reweighted


class RecoveryResult(NamedTuple):
    """What :func:`recover_rig_params` returns.

    Attributes:
        params: ``(F, P)`` recovered parameters (frame 0 is ``first_params``).
        residuals: ``(F,)`` RMS vertex error in file units.
        relative_error: ``(F,)`` largest vertex error divided by the rig's bounding-box diagonal.
        iterations: ``(F,)`` LBFGS iterations (0 for the given first frame; in clip mode the
            per-frame pass plus the joint pass).
        evaluations: ``(F,)`` rig evaluations (with gradients).
        energy: ``(F,)`` final energy per frame.
        solved: ``(S,)`` indices of the parameters solved for.
        seconds: wall time of the solve.
    """

    params: torch.Tensor
    residuals: torch.Tensor
    relative_error: torch.Tensor
    iterations: torch.Tensor
    evaluations: torch.Tensor
    energy: torch.Tensor
    solved: torch.Tensor
    seconds: float


# the defaults of the solver's options are the config's (task: rig_recovery's recovery section): one definition
_OPT = RecoveryOptions()
_PERIODIC_WEIGHT = RetargetRecoveryOptions().periodic_weight


def recover_rig_params(rig: RigBase, desired_vertices, first_params, *, wu: float = _OPT.wu, ws: float = _OPT.ws,
                       solve: Optional[Sequence[str]] = None, mode: str = _OPT.mode, max_iter: int = _OPT.max_iter,
                       tolerance: float = _OPT.tolerance, history_size: int = _OPT.history_size,
                       reference_params=None, warm_start: str = _OPT.warm_start,
                       precondition: str = _OPT.precondition, clip_max_iter: int = _OPT.clip_max_iter,
                       prior: float = 0.0, prior_params=None, periodic: bool = False,
                       periodic_weight: float = _PERIODIC_WEIGHT, reweight: int = 0, reweight_above: float = 0.015,
                       reweight_hold: Optional[Sequence[str]] = None,
                       threads: Optional[int] = 1,
                       progress: bool = False) -> RecoveryResult:
    """Recover rig parameters whose meshes match ``desired_vertices``, frame by frame.

    Args:
        rig: a :class:`~torchretarget.rig.Rig` (autograd) or :class:`~torchretarget.rig.BlackBoxRig`
            (finite differences).
        desired_vertices: ``(F, V, 3)`` desired meshes in the rig's vertex order.
        first_params: ``(P,)`` the first frame's parameters (given by the user; not solved).
        wu: weight of the bone-length term (the thesis: 5000, a near-hard constraint).
        ws: weight of the temporal term: 5e-4 is the thesis's 0.01 in these units (Em a per-vertex
            mean in squared percent of the diagonal, angles in radians; see
            :mod:`torchretarget.recover.energy`).
        solve: parameter names, controller names or glob patterns to solve for; the others are held
            at ``first_params``. None: all.
        mode: ``"per_frame"`` (warm-started sequential solves) or ``"clip"`` (all frames together).
        max_iter: LBFGS iterations per frame.
        tolerance: stop when the energy changes less than this between iterations (energies are in
            squared percent of the diagonal: 1e-5 is far below a visible error).
        history_size: LBFGS memory.
        reference_params: ``(P,)`` pose whose bone lengths are kept (default ``first_params``).
        warm_start: initial guess of frame ``f``: ``"previous"`` (frame ``f-1``'s solution, as in the
            thesis) or ``"extrapolate"`` (``2 g_{f-1} - g_{f-2}``, constant velocity; fewer iterations
            on smooth motion). The temporal term always pulls towards ``g_{f-1}``.
        precondition: the linear change of variables LBFGS works in (the minimum is the same):
            ``"gauss_newton"`` (default) whitens the Gauss-Newton matrix of the frame's energy at the
            warm start (``S + 1`` rig evaluations in one batch per frame; LBFGS then converges in a
            few iterations, as Newton would), ``"diagonal"`` scales by the diagonal curvature at the
            reference pose (computed once), ``"none"`` uses the parameters as they are.
        clip_max_iter: LBFGS iterations of the joint solve in clip mode.
        prior: weight of ``Ep = sum_p w_p ((g_p - g0_p) / s_p)^2`` over the solved parameters, towards
            ``prior_params`` (default ``first_params``): among parameter sets that fit a frame
            equally (a twist null space), the one with least motion away from where the clip started.
            A number (one weight for all) or ``(P,)`` weights per parameter (the chooser's soft
            hold); 0 (default) leaves the thesis's energy unchanged.
        prior_params: ``(P,)`` or ``(F, P)`` (per frame) where the prior pulls (None: ``first_params``):
            e.g. the source's rotations in the target's axes
            (:func:`~torchretarget.recover.chooser.source_prior_targets`).
        periodic: the clip is a loop: the last frame is also pulled towards frame 0's parameters
            with weight ``periodic_weight`` (an ``Es``-like term) while solving, and what gap is
            left is spread over the last frames (:func:`close_loop`), so the recovered loop closes.
        periodic_weight: weight of that term (1: a hundred times ``ws``).
        reweight: rounds of reweighted least squares after the solve (0: the thesis's ``Em``): each
            round weighs up the vertices further than ``reweight_above`` from their desired positions
            (:func:`~torchretarget.recover.energy.reweighted`) and solves the clip again from the last
            round's parameters, trading a little mean error for the worst vertex.
        reweight_above: that distance, as a fraction of the rig's bounding-box diagonal.
        reweight_hold: parameter names or patterns (of those solved) the reweighted rounds hold exactly at
            the first solve's values, frame by frame (e.g. the chooser's held and slow ones,
            :meth:`~torchretarget.recover.chooser.ParameterChoice.held_names`): only the others chase the
            worst vertices, so the null space the first solve settled stays settled. Morph weights stay
            free (the vertex term's rest positions take the first frame's held ones). None: all free.
        threads: torch CPU threads during the solve (restored after); the rig's tensors are small and
            intra-op threading costs more than it gains. None keeps torch's setting.
        progress: show a progress bar.

    Returns:
        :class:`RecoveryResult` with ``params (F, P)``, ``residuals (F,)``, ``iterations (F,)``...

    Raises:
        InputError: shapes that do not match the rig, NaN/inf values, parameters outside the rig's
            bounds, unknown names in ``solve``, or an unknown ``mode``.

    Convention: vertices in file units, in the rig's vertex order; parameters as the rig defines them.
    """
    desired = as_tensor(desired_vertices, "desired_vertices", dtype=rig.dtype)
    if desired.dim() == 2:
        desired = desired[None]
    check_shape(desired, "desired_vertices", ("F", rig.n_vertices, 3))
    check_finite(desired, "desired_vertices")
    if desired.shape[0] == 0:
        raise InputError("desired_vertices: expected at least one frame, got 0")
    first = as_tensor(first_params, "first_params", dtype=rig.dtype).reshape(-1) \
        if not isinstance(first_params, torch.Tensor) else first_params.to(rig.dtype)
    if first.dim() != 1 or first.shape[0] != rig.n_params:
        raise InputError(f"first_params: expected {rig.n_params} values (the rig's parameters), got shape "
                         f"{tuple(first.shape)}")
    check_finite(first, "first_params")
    out_lo, out_hi = first < rig.lower - 1e-6, first > rig.upper + 1e-6
    if bool((out_lo | out_hi).any()):
        i = int(torch.nonzero(out_lo | out_hi)[0])
        raise InputError(f"first_params: {rig.param_names[i]} = {float(first[i]):.6g} is outside its bounds "
                         f"[{float(rig.lower[i]):.6g}, {float(rig.upper[i]):.6g}]")
    if warm_start not in ("previous", "extrapolate"):
        raise InputError(f"warm_start: expected 'previous' or 'extrapolate', got {warm_start!r}")
    if precondition is True or precondition is False:
        precondition = "gauss_newton" if precondition else "none"
    if precondition not in ("gauss_newton", "diagonal", "none"):
        raise InputError(f"precondition: expected 'gauss_newton', 'diagonal' or 'none', got {precondition!r}")
    if mode not in ("per_frame", "clip"):
        raise InputError(f"mode: expected 'per_frame' or 'clip', got {mode!r}")
    prior_w = as_tensor(prior, "prior", dtype=rig.dtype, device=rig.device).reshape(-1) if not isinstance(
        prior, (int, float)) else torch.full((rig.n_params,), float(prior), dtype=rig.dtype, device=rig.device)
    if prior_w.shape[0] != rig.n_params or not bool(torch.isfinite(prior_w).all()) or bool((prior_w < 0).any()):
        raise InputError(f"prior: expected a weight >= 0 or {rig.n_params} of them (one per parameter), got "
                         f"shape {tuple(prior_w.shape)}")
    for name, value in (("wu", wu), ("ws", ws), ("tolerance", tolerance), ("periodic_weight", periodic_weight)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise InputError(f"{name}: expected a finite number >= 0, got {value!r}")
    if not (isinstance(max_iter, int) and max_iter >= 1):
        raise InputError(f"max_iter: expected an integer >= 1, got {max_iter!r}")
    if isinstance(reweight, bool) or not (isinstance(reweight, int) and reweight >= 0):
        raise InputError(f"reweight: expected an integer >= 0 (rounds), got {reweight!r}")
    if not (isinstance(reweight_above, (int, float)) and math.isfinite(reweight_above) and reweight_above > 0):
        raise InputError(f"reweight_above: expected a fraction of the diagonal > 0, got {reweight_above!r}")
    ref = first if reference_params is None else as_tensor(reference_params, "reference_params",
                                                            dtype=rig.dtype).reshape(-1)
    if ref.shape != first.shape:
        raise InputError(f"reference_params: expected {rig.n_params} values, got {tuple(ref.shape)}")
    check_finite(ref, "reference_params")
    idx = rig.resolve(solve)
    prior_at = first[None] if prior_params is None else as_tensor(prior_params, "prior_params", dtype=rig.dtype)
    if prior_at.dim() == 1:
        prior_at = prior_at[None]
    if prior_at.dim() != 2 or prior_at.shape[1] != rig.n_params or prior_at.shape[0] not in (1, desired.shape[0]):
        raise InputError(f"prior_params: expected {rig.n_params} values or ({desired.shape[0]}, {rig.n_params}) "
                         f"(one row per frame), got shape {tuple(prior_at.shape)}")
    check_finite(prior_at, "prior_params")
    extra = _ExtraTerms(rig, idx, prior_w, prior_at, periodic_weight if periodic else 0.0)
    idx_rw, extra_rw = idx, extra
    if reweight_hold:  # (checked with or without rounds: a misspelt name is refused either way)
        try:
            named = rig.resolve(reweight_hold)  # (a string is one name or pattern, not its characters)
        except InputError as e:
            raise InputError(f"reweight_hold: {e}") from None
    if reweight and reweight_hold:
        keep = set(named.tolist()) - set(rig._morph_param.tolist() if hasattr(rig, "_morph_param") else [])
        idx_rw = torch.as_tensor([i for i in idx.tolist() if i not in keep], dtype=torch.long, device=idx.device)
        if len(idx_rw) == 0:
            raise InputError(f"reweight_hold: holds every solved parameter ({len(idx)}); nothing is left to "
                             f"reweight")
        extra_rw = _ExtraTerms(rig, idx_rw, prior_w, prior_at, periodic_weight if periodic else 0.0)

    old_threads = torch.get_num_threads()
    if threads:
        torch.set_num_threads(int(threads))
    try:
        args = (rig, desired, first, ref, idx, wu, ws, mode, max_iter, tolerance, history_size, warm_start,
                precondition, clip_max_iter)
        res = _recover(*args, progress, extra)
        weights, seconds, solved = None, res.seconds, res.solved
        args = args[:4] + (idx_rw,) + args[5:]
        held = res.params if len(idx_rw) < len(idx) else None  # the first solve's values of the held ones
        for k in range(reweight):
            with torch.no_grad():
                errors = torch.cat([(rig.forward(res.params[s:s + 64]).vertices - desired[s:s + 64]).norm(dim=-1)
                                    for s in range(0, desired.shape[0], 64)])
            weights = reweighted(errors, reweight_above * float(rig.diagonal), weights)
            res = _recover(*args, False, extra_rw, weights=weights, guesses=res.params, held=held)
            seconds += res.seconds
        return res._replace(seconds=seconds, solved=solved)
    finally:
        torch.set_num_threads(old_threads)


_RESTARTS = 3  # per frame: LBFGS attempts after the first, each whitened where the last stopped
_TRUSTED = 10  # a frame's solve that took at most this many LBFGS iterations is not checked (easy frames: 3-5)


def _stencil(z0: torch.Tensor, h: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``(S + 1, S)`` free variables: ``z0`` and ``z0 + h_i e_i``."""
    st = z0.expand(len(idx) + 1, -1).clone()
    ar = torch.arange(len(idx), device=z0.device)
    st[1 + ar, ar] += h
    return st


def close_loop(params: torch.Tensor, window: Optional[int] = None) -> torch.Tensor:
    """``(F, S)`` parameters whose last frame is the first, the gap spread over the last frames.

    The remaining gap ``g = p[F-1] - p[0]`` is removed by ``p[f] -= r(f) g`` with a ramp ``r`` from
    0 to 1 over the last ``window`` frames (default a quarter of the clip, 2 to 8 frames): no pop
    at the loop's seam, the rest of the clip untouched.
    """
    n = params.shape[0]
    k = window or max(2, min(8, n // 4))
    k = min(k, n - 1)
    gap = params[-1] - params[0]
    ramp = torch.zeros(n, dtype=params.dtype, device=params.device)
    ramp[n - k:] = torch.linspace(0, 1, k + 1, dtype=params.dtype, device=params.device)[1:]
    return params - ramp[:, None] * gap[None]


def close_rig_loop(rig, params: torch.Tensor, idx) -> torch.Tensor:
    """``params (F, P)`` with the solved parameters ``idx`` joined end to end (:func:`close_loop`) and kept
    within the rig's bounds; the others as they are."""
    out = params.clone()
    out[:, idx] = torch.maximum(torch.minimum(close_loop(params[:, idx]), rig.upper[idx]), rig.lower[idx])
    return out


class _ExtraTerms:
    """The prior ``prior * Ep`` towards ``at`` (``(1, P)`` or ``(F, P)``, per frame) and, for a loop, the last
    frame's pull towards frame 0."""

    def __init__(self, rig, idx, prior: torch.Tensor, at: torch.Tensor, closing: float):
        self.idx, self.closing = idx, float(closing)
        self.prior = prior.to(at.dtype)[idx]  # (S,)
        self.at = (at[None] if at.dim() == 1 else at).detach()
        self.scale = rig.param_scale.to(at.dtype)

    def __call__(self, p: torch.Tensor, frames: torch.Tensor, n_frames: int, first: torch.Tensor) -> torch.Tensor:
        """``(B,)`` extra energy of parameters ``p (B, P)`` at frame numbers ``frames (B,)``."""
        e = p.new_zeros(p.shape[0])
        if bool((self.prior > 0).any()):
            at = self.at[frames] if self.at.shape[0] > 1 else self.at
            e = e + (self.prior * ((p - at) / self.scale)[:, self.idx].pow(2)).sum(-1)
        if self.closing > 0 and n_frames > 2:
            last = (frames == n_frames - 1).to(p.dtype)
            e = e + self.closing * last * ((p - first) / self.scale)[:, self.idx].pow(2).sum(-1)
        return e

    def weight(self, frame: int, n_frames: int) -> torch.Tensor:
        """``(S,)`` the diagonal weights these terms add to a frame's Gauss-Newton matrix."""
        return self.prior.double() + (self.closing if (frame == n_frames - 1 and n_frames > 2) else 0.0)


def _recover(rig, desired, first, ref, idx, wu, ws, mode, max_iter, tolerance, history_size, warm_start,
             precondition, clip_max_iter, progress, extra=None, weights=None, guesses=None,
             held=None) -> RecoveryResult:
    """The solve of :func:`recover_rig_params`; ``weights (F, V)`` weigh ``Em``'s vertices, ``guesses (F, P)``
    (a last round's parameters) is each frame's first guess instead of the previous frame's; ``held (F, P)``:
    each frame's values of the parameters not in ``idx`` (None: the first frame's for every frame)."""
    from ..rig.rig import Rig
    from tqdm.auto import tqdm

    start = time.perf_counter()
    energy = RecoveryEnergy(rig, ref)
    scale = rig.param_scale[idx].to(rig.dtype)
    # free variables in the parameters' own units; the soft bounds are the identity in the middle
    bounds = SoftBounds(rig.lower[idx], rig.upper[idx], torch.ones_like(scale), margin_scale=scale)
    # the vertex term's rest positions take the first frame's held values (morph weights included); the
    # held values themselves are ``held``'s per frame where given (base_of)
    skinned = SkinnedVertexTerm(rig, first, idx, desired, energy.length, weights) if isinstance(rig, Rig) else None
    n_s = len(idx)
    n_frames = desired.shape[0]
    if extra is None:
        extra = _ExtraTerms(rig, idx, torch.zeros_like(first), first, 0.0)

    def full(base: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """``(B, P)`` parameters from held values ``(P,)`` or ``(B, P)`` and free variables ``(B, S)``."""
        return base.expand(z.shape[0], -1).index_copy(1, idx, bounds.to_params(z))

    def base_of(f: int, prev: torch.Tensor) -> torch.Tensor:
        """``(P,)`` frame ``f``'s held values: ``held``'s, else the previous frame's (so the first's)."""
        return prev if held is None else held[f]

    def frame_energy(p: torch.Tensor, frames, prev: torch.Tensor) -> torch.Tensor:
        """Summed energy of parameters ``p (B, P)`` against desired ``frames``, temporal term to ``prev``."""
        numbers = torch.arange(n_frames, device=p.device)[frames]
        more = extra(p, numbers, n_frames, first)
        if skinned is not None:
            em, joints = skinned(p, frames)
            return (energy.total(RigOutput(None, joints), p, None, wu=wu, ws=ws, prev=prev, em=em) + more).sum()
        out = rig.forward(p, active=idx)
        em = None if weights is None else \
            (weights[frames] * ((out.vertices - desired[frames]) / energy.length).pow(2).sum(-1)).mean(-1)
        return (energy.total(out, p, desired[frames], wu=wu, ws=ws, prev=prev, em=em) + more).sum()

    def gauss_newton_metric(base: torch.Tensor, z0: torch.Tensor, f: int = 1) -> torch.Tensor:
        """``T (S, S)`` with ``T^T H T = I`` for the Gauss-Newton matrix ``H`` of the energy at ``z0``.

        Forward differences of the rig in one batched evaluation of ``S + 1`` parameter vectors: of
        the skinning transforms for the differentiable rig (``H_m = D^T Q D``, no vertex-sized
        work), of the vertices for other rigs.
        """
        h = 1e-3 * scale
        st = full(base, _stencil(z0, h, idx))
        return whitening_metric(rig, energy, skinned, st, h, wu, ws + extra.weight(f, n_frames), frame=f)

    if precondition == "diagonal":
        fixed_metric = torch.diag(curvature_scale(rig, energy, ref, idx, ws))
    elif precondition == "none":
        fixed_metric = torch.diag(scale)
    else:
        fixed_metric = None

    params = first.expand(n_frames, -1).clone()
    metrics = [torch.eye(n_s, dtype=rig.dtype, device=first.device)] * n_frames
    iterations = torch.zeros(n_frames, dtype=torch.long, device=first.device)
    evaluations = torch.zeros(n_frames, dtype=torch.long, device=first.device)
    bar = tqdm(total=max(n_frames - 1, 0), desc="recover rig parameters", unit="frame", disable=not progress,
               leave=False)
    for f in range(1, n_frames):
        prev = params[f - 1].detach()
        hb = base_of(f, prev)
        frames = slice(f, f + 1)

        def solve_from(z0):
            """``(z, energy, hard, metric)``: LBFGS from ``z0``, whitened again where it stops.

            LBFGS's stopping test (the energy changing less than ``tolerance`` per iteration) also
            fires while it crawls through a valley the warm start's metric misjudges (Casual Female's
            Jump: frame 1 stopped at 0.37 % with the true parameters' energy 2.7x lower). So where an
            attempt stops, the Gauss-Newton metric is formed there and the Newton decrement
            ``|T^T g|^2 / 2`` (the decrease a Newton step predicts) decides: below ``tolerance`` the
            frame is done, else LBFGS starts again from there in the new variables. ``hard``: still
            not converged after the restarts, or an attempt used up max_iter.
            """
            hard = False
            metric = gauss_newton_metric(hb, z0, f) if fixed_metric is None else fixed_metric
            for attempt in range(1 + _RESTARTS):
                u = torch.zeros(n_s, dtype=rig.dtype, device=first.device, requires_grad=True)

                def closure():
                    opt.zero_grad()
                    e = frame_energy(full(hb, (z0 + metric @ u)[None]), frames, prev[None])
                    e.backward()
                    return e

                opt = torch.optim.LBFGS([u], lr=1.0, max_iter=max_iter, history_size=history_size,
                                        tolerance_grad=1e-9, tolerance_change=tolerance,
                                        line_search_fn="strong_wolfe")
                opt.step(closure)
                state = opt.state[opt._params[0]]
                n_iter = int(state.get("n_iter", 0))
                iterations[f] += n_iter
                evaluations[f] += int(state.get("func_evals", 0))
                hard = hard or n_iter >= max_iter
                z0 = (z0 + metric @ u.detach()).detach()
                if fixed_metric is not None or (n_iter <= _TRUSTED and not hard):
                    return z0, None, hard, metric  # converged in a few Newton-like steps: trusted as is
                z = z0.clone().requires_grad_(True)
                evaluations[f] += 1
                e = frame_energy(full(hb, z[None]), frames, prev[None])
                grad, = torch.autograd.grad(e, z)
                e = float(e.detach())
                used = metric
                metric = gauss_newton_metric(hb, z0, f)
                if 0.5 * float((metric.T @ grad).pow(2).sum()) < tolerance:
                    return z0, e, hard, used
            return z0, e, True, metric

        guess = prev if (warm_start == "previous" or f < 2) else 2 * prev - params[f - 2]
        if guesses is not None:
            guess = guesses[f]
        z, e, hard, metrics[f] = solve_from(bounds.to_free(guess[idx]))
        if hard and warm_start == "extrapolate" and f >= 2:
            # a fast frame: the extrapolated guess may sit in another basin (RobotExpressive's Punch:
            # the fingers wind up by 4 pi); start again from the previous frame's solution, keep the lower energy
            z2, e2, _, metric2 = solve_from(bounds.to_free(prev[idx]))
            if e2 is None:
                with torch.no_grad():
                    e2 = float(frame_energy(full(hb, z2[None]), frames, prev[None]))
            if e2 < e:
                z, e, metrics[f] = z2, e2, metric2
        with torch.no_grad():
            params[f] = full(hb, z[None])[0]
        bar.update(1)
    bar.close()

    if mode == "clip" and n_frames > 1:
        base = first.detach() if held is None else held[1:].detach()
        z0 = bounds.to_free(params[1:, idx]).detach()
        tm = torch.stack(metrics[1:])  # (F - 1, S, S): each frame's metric, block-diagonal
        u = torch.zeros(n_frames - 1, n_s, dtype=rig.dtype, device=first.device, requires_grad=True)

        def clip_closure():
            opt.zero_grad()
            rest = full(base, z0 + (tm @ u[..., None])[..., 0])
            e = frame_energy(rest, slice(1, n_frames), torch.cat([first.detach()[None], rest[:-1]]))
            e.backward()
            return e

        opt = torch.optim.LBFGS([u], lr=1.0, max_iter=clip_max_iter, history_size=history_size,
                                tolerance_grad=1e-9, tolerance_change=tolerance, line_search_fn="strong_wolfe")
        opt.step(clip_closure)
        state = opt.state[opt._params[0]]
        iterations[1:] += int(state.get("n_iter", 0))
        evaluations[1:] += int(state.get("func_evals", 0))
        with torch.no_grad():
            params[1:] = full(base, z0 + (tm @ u.detach()[..., None])[..., 0])

    if extra.closing > 0 and n_frames > 2:
        with torch.no_grad():
            params = close_rig_loop(rig, params, idx)

    with torch.no_grad():
        prevs = torch.cat([params[:1], params[:-1]])
        err, rel, en = [], [], []
        for s in range(0, n_frames, 64):
            p = params[s:s + 64]
            out = rig.forward(p)
            d = (out.vertices - desired[s:s + 64]).norm(dim=-1)
            err.append(d.pow(2).mean(-1).sqrt())
            rel.append(d.max(-1).values / rig.diagonal)
            en.append(energy.total(out, p, desired[s:s + 64], wu=wu, ws=ws, prev=prevs[s:s + 64]))
    return RecoveryResult(params.detach(), torch.cat(err), torch.cat(rel), iterations, evaluations,
                          torch.cat(en).detach(), idx, time.perf_counter() - start)


def whitening_metric(rig: RigBase, energy: RecoveryEnergy, skinned, stencil: torch.Tensor, h: torch.Tensor,
                     wu: float, temporal: float, frame: Optional[int] = None) -> torch.Tensor:
    """``T (S, S)`` with ``T^T H T = I``, ``H`` the Gauss-Newton matrix of one frame's energy.

    ``stencil (S + 1, P)`` holds the base parameters and ``S`` forward steps ``h (S,)``: the rig is
    evaluated once for all of them, through the skinning transforms when ``skinned`` is given (no
    vertex-sized work), else through the vertices. ``temporal`` is the weight of the parameter
    terms (``ws``, or ``ws alpha + wb (1 - alpha)`` in refinement). ``frame``: the desired frame whose vertex
    weights count (a weighted ``Em`` only; the skinned path's, the vertex path weighs every vertex alike: a
    preconditioner, so only the convergence rate depends on it).
    """
    n_s = len(h)
    scale = h / 1e-3
    with torch.no_grad():
        if skinned is not None:
            h_m, joints = skinned.gauss_newton(stencil, h, frame)
        else:
            out = rig.forward(stencil)
            joints = out.joints
            dv = ((out.vertices[1:] - out.vertices[:1]).double() / h.double()[:, None, None]
                  / energy.length).reshape(n_s, -1)
            h_m = dv @ dv.T / rig.n_vertices
        lengths = energy.bone_lengths(joints).double()
        dl = (lengths[1:] - lengths[:1]) / h.double()[:, None] / energy.length
        hess = h_m + wu * dl @ dl.T + torch.diag(temporal / scale.double() ** 2)
        eye = torch.eye(n_s, dtype=hess.dtype, device=hess.device)
        hess = hess + (1e-9 * hess.diagonal().mean() + 1e-12) * eye
        chol = torch.linalg.cholesky(hess)
        return torch.linalg.solve_triangular(chol.T, eye, upper=True).to(rig.dtype)


def curvature_scale(rig: RigBase, energy: RecoveryEnergy, at: torch.Tensor, idx: torch.Tensor, ws: float,
                    step: float = 1e-3) -> torch.Tensor:
    """``(S,)`` inverse square roots of the diagonal Gauss-Newton curvature of ``Em + ws Es`` at ``at``.

    Forward differences of the vertices, all parameters in one batched rig evaluation.
    """
    h = (step * rig.param_scale[idx]).to(at.dtype)
    stencil = at.expand(len(idx) + 1, -1).clone()
    stencil[1 + torch.arange(len(idx), device=at.device), idx] += h
    with torch.no_grad():
        v = rig.forward(stencil).vertices
    dv = (v[1:] - v[:1]) / h[:, None, None] / energy.length
    curv = dv.pow(2).sum(-1).mean(-1) + ws / rig.param_scale[idx].to(at.dtype) ** 2
    scale = curv.clamp_min(1e-12).rsqrt()
    # parameters that move nothing get the temporal term's scale, not an enormous one
    return torch.minimum(scale, rig.param_scale[idx].to(at.dtype) / max(ws, 1e-12) ** 0.5)
