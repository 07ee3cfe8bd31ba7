"""Keyframe refinement of recovered rig parameters (thesis section 3.3, equations 3.12-3.13).

The user edits some parameters at a few frames; each edited frame becomes a **keyframe** whose whole
parameter vector is held exactly (the edited entries take the user's values, the others keep their
current values). Frame 0 is always a keyframe, and so are the keyframes of earlier refinements.
Between two consecutive keyframes ``a < b`` every frame ``f`` weighs its two temporal terms with

    ``alpha_f = (b - f) / (b - a)``    (1 next to ``a``, 0 at ``b``; 1 after the last keyframe)

the thesis's "ratio of the distance to the forward keyframe over the distance between the two
keyframes": ``Es`` (towards frame ``f - 1``, which carries ``a``'s influence forwards) counts
``ws * alpha_f``, ``Eb`` (towards frame ``f + 1``, which carries ``b``'s backwards) counts
``wb * (1 - alpha_f)``, so the nearer keyframe weighs more.

How each span is solved: all free frames of a span ``(a, b)`` **jointly**, with both ends fixed, by
LBFGS on ``sum_f Em + wu Eu + ws alpha_f Es + wb (1 - alpha_f) Eb`` (in variables whitened by each
frame's Gauss-Newton matrix). Frame by frame sweeps would need many forward/backward passes to
converge because the frames are chained; the joint solve sees both neighbours at once and costs
only a few LBFGS iterations. Spans are independent given their keyframes, so only spans that touch
an edited keyframe are recomputed; every other frame is returned bit for bit.

How the desired meshes follow an edit (``propagate=True``, the default): the thesis re-runs motion
transfer with E5/E6 so that the desired meshes near an edit follow the edited keyframe. In rig
space the same effect is obtained by blending the keyframes' parameter edits ``delta_k`` with the
alpha weights, ``d_f = alpha_f delta_a + (1 - alpha_f) delta_b``, and moving each desired mesh by
the rig's displacement ``Phi(g_f + d_f) - Phi(g_f)`` (the part of the desired mesh the rig could not
fit is kept). Without it the tiny ``ws`` (5e-4) cannot move frames against ``Em`` and an edit stays
a step. :mod:`torchretarget.transfer.refine` propagates at the mesh level with E5/E6 instead.

Values outside a parameter's bounds are **refused** (``InputError``), never clamped: a keyframe is
held exactly, so clamping would silently hold something else than what the user asked for.

Convention: parameters ``(F, P)`` as the rig defines them (radians, file units, weights); vertices
``(F, V, 3)`` in file units in the rig's vertex order; frames are 0-based.
"""
from __future__ import annotations

import difflib
import math
import time
from typing import Dict, Iterable, List, Mapping, NamedTuple, Optional, Sequence, Tuple

import torch

from ..core.checks import as_tensor, check_finite, check_shape
from ..core.errors import InputError
from ..rig.rig import RigBase, RigOutput
from .bounds import SoftBounds
from .energy import RecoveryEnergy, SkinnedVertexTerm
from .recovery import _stencil, whitening_metric

Keyframes = Mapping[int, Mapping[str, float]]


class RefinementResult(NamedTuple):
    """What :func:`refine_rig_params` returns.

    Attributes:
        params: ``(F, P)`` refined parameters (keyframes exact, untouched spans identical to the input).
        desired: ``(F, V, 3)`` the desired meshes the spans were solved against (moved by the edits
            when ``propagate``; the input elsewhere).
        recomputed: sorted 0-based frames that were solved again (keyframes excluded).
        keyframes: sorted frames held exactly (frame 0, earlier keyframes, the edits).
        edited: sorted frames the user edited.
        spans: ``(a, b)`` pairs of keyframes whose interior was solved (``b = F`` for the tail after
            the last keyframe).
        iterations: LBFGS iterations per recomputed span, in the order of ``spans``.
        seconds: wall time.
    """

    params: torch.Tensor
    desired: torch.Tensor
    recomputed: List[int]
    keyframes: List[int]
    edited: List[int]
    spans: List[Tuple[int, int]]
    iterations: List[int]
    seconds: float


def keyframe_alpha(n_frames: int, keyframes: Iterable[int], device=None) -> torch.Tensor:
    """``(F,)`` the temporal distance ratio ``alpha_f = (b - f) / (b - a)`` of eq. (3.10)/(3.12).

    ``a <= f`` and ``b > f`` are the nearest keyframes before and after ``f``; keyframes get 1, and
    so does every frame after the last keyframe (only forward propagation there).

    Args:
        n_frames: ``F``.
        keyframes: 0-based keyframe indices (frame 0 is added).

    Returns:
        ``(F,)`` float64 weights in [0, 1].

    Example:
        >>> keyframe_alpha(7, [0, 5]).tolist()
        [1.0, 0.8, 0.6, 0.4, 0.2, 1.0, 1.0]
    """
    keys = sorted(set(int(k) for k in keyframes) | {0})
    alpha = torch.ones(n_frames, dtype=torch.float64, device=device)
    for a, b in zip(keys[:-1], keys[1:]):
        f = torch.arange(a + 1, b, dtype=torch.float64, device=device)
        alpha[a + 1:b] = (b - f) / (b - a)
    return alpha


def parse_keyframes(rig: RigBase, keyframes: Keyframes, n_frames: int, where: str = "keyframes"
                    ) -> Dict[int, Dict[int, float]]:
    """Validate ``{frame: {param_name: value}}`` against the rig; returns ``{frame: {param_index: value}}``.

    Raises:
        InputError: a frame that is not an integer in ``[0, F)``, an unknown parameter name (with the
            closest names), a value that is not a finite number or is outside the parameter's bounds.
    """
    if not isinstance(keyframes, Mapping):
        raise InputError(f"{where}: expected a mapping {{frame: {{parameter: value}}}}, got {type(keyframes).__name__}")
    names = list(rig.param_names)
    out: Dict[int, Dict[int, float]] = {}
    for frame, edits in keyframes.items():
        try:
            f = int(frame)
            if isinstance(frame, float) and f != frame:
                raise ValueError
        except (TypeError, ValueError):
            raise InputError(f"{where}: frame {frame!r} is not an integer frame index") from None
        if not 0 <= f < n_frames:
            raise InputError(f"{where}: frame {f} is out of range: the clip has {n_frames} frames (0..{n_frames - 1})")
        if not isinstance(edits, Mapping) or not edits:
            raise InputError(f"{where}[{f}]: expected a non-empty mapping {{parameter: value}}, got {edits!r}")
        for name, value in edits.items():
            if name not in names:
                close = difflib.get_close_matches(str(name), names, n=3, cutoff=0.5)
                hint = f" (similar: {', '.join(close)})" if close else f" (the rig has {', '.join(names[:6])}...)"
                raise InputError(f"{where}[{f}]: the rig has no parameter named {name!r}{hint}")
            try:
                v = float(value)
            except (TypeError, ValueError):
                raise InputError(f"{where}[{f}].{name}: expected a number, got {value!r}") from None
            if not math.isfinite(v):
                raise InputError(f"{where}[{f}].{name}: expected a finite number, got {value!r}")
            i = names.index(name)
            lo, hi = float(rig.lower[i]), float(rig.upper[i])
            if v < lo - 1e-9 or v > hi + 1e-9:
                raise InputError(f"{where}[{f}].{name}: value {v:.6g} is outside the parameter's bounds "
                                 f"[{lo:.6g}, {hi:.6g}] (refused, not clamped: a keyframe is held exactly)")
            out.setdefault(f, {})[i] = v
    return out


def touched_spans(n_frames: int, keys: Sequence[int], edited: Iterable[int]) -> List[Tuple[int, int]]:
    """The spans ``(a, b)`` of consecutive keyframes next to an edited keyframe (``b = F``: the tail)."""
    keys = sorted(set(keys))
    bounds = keys + [n_frames]
    spans = set()
    for k in edited:
        j = keys.index(k)
        if j > 0:
            spans.add((keys[j - 1], k))
        spans.add((k, bounds[j + 1]))
    return sorted(s for s in spans if s[1] - s[0] > 1)


def refine_rig_params(rig: RigBase, desired_vertices, params, keyframes: Keyframes, *,
                      previous_keyframes: Iterable[int] = (), wu: float = 5000.0, ws: float = 5e-4,
                      wb: Optional[float] = None, solve: Optional[Sequence[str]] = None, propagate: bool = True,
                      reference_params=None, max_iter: int = 200, tolerance: float = 1e-5,
                      history_size: int = 20, threads: Optional[int] = 1, progress: bool = False
                      ) -> RefinementResult:
    """Apply keyframe edits to recovered rig parameters and propagate them forwards and backwards.

    Args:
        rig: a :class:`~torchretarget.rig.Rig` or :class:`~torchretarget.rig.BlackBoxRig`.
        desired_vertices: ``(F, V, 3)`` the desired meshes of the recovery (or of the motion transfer).
        params: ``(F, P)`` the current parameters (e.g. ``recover_rig_params(...).params``).
        keyframes: ``{frame: {parameter_name: value}}`` edits, 0-based frames; each edited frame is
            held exactly (unedited parameters of that frame keep their current values).
        previous_keyframes: frames already held by earlier refinements (held at their current
            values); frame 0 always is.
        wu: weight of the bone-length term (thesis: 5000).
        ws: weight of the forward temporal term ``Es`` (5e-4: the thesis's 0.01 in our units, see
            :func:`~torchretarget.recover.recover_rig_params`), times ``alpha_f``.
        wb: weight of the backward term ``Eb``, times ``1 - alpha_f`` (None: ``ws``, as the thesis).
        solve: names / controllers / globs of the parameters solved for (None: all); the others
            follow the blended edit ``d_f`` exactly.
        propagate: move the desired meshes by the rig displacement of the blended edits (see the
            module docstring); False solves against the given desired meshes unchanged.
        reference_params: ``(P,)`` pose whose bone lengths ``Eu`` keeps (default: frame 0).
        max_iter: LBFGS iterations per span.
        tolerance: stop when the span's energy per frame changes less than this between iterations
            (as in recovery: energies are in squared percent of the diagonal).
        history_size: LBFGS memory.
        threads: torch CPU threads during the solve (restored after); None keeps torch's setting.
        progress: show a progress bar over the spans.

    Returns:
        :class:`RefinementResult` with ``params (F, P)`` and ``recomputed`` (the frames solved again).

    Raises:
        InputError: shapes that disagree with the rig, NaN, an edit naming an unknown parameter, a frame
            out of range, a value outside its bounds (refused), negative weights.
    """
    desired = as_tensor(desired_vertices, "desired_vertices", dtype=rig.dtype)
    dims = check_shape(desired, "desired_vertices", ("F", rig.n_vertices, 3))
    check_finite(desired, "desired_vertices")
    n_frames = dims["F"]
    current = as_tensor(params, "params", dtype=rig.dtype)
    check_shape(current, "params", (n_frames, rig.n_params))
    check_finite(current, "params")
    for name, value in (("wu", wu), ("ws", ws), ("wb", ws if wb is None else wb), ("tolerance", tolerance)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise InputError(f"{name}: expected a finite number >= 0, got {value!r}")
    if not (isinstance(max_iter, int) and max_iter >= 1):
        raise InputError(f"max_iter: expected an integer >= 1, got {max_iter!r}")
    edits = parse_keyframes(rig, keyframes, n_frames)
    prev_keys = set()
    for k in previous_keyframes:
        if not (isinstance(k, int) or float(k).is_integer()) or not 0 <= int(k) < n_frames:
            raise InputError(f"previous_keyframes: frame {k!r} is out of range: the clip has {n_frames} frames "
                             f"(0..{n_frames - 1})")
        prev_keys.add(int(k))
    ref = current[0] if reference_params is None else as_tensor(reference_params, "reference_params",
                                                                 dtype=rig.dtype).reshape(-1)
    if ref.shape != (rig.n_params,):
        raise InputError(f"reference_params: expected {rig.n_params} values, got {tuple(ref.shape)}")
    idx = rig.resolve(solve)
    wb = ws if wb is None else wb

    old_threads = torch.get_num_threads()
    if threads:
        torch.set_num_threads(int(threads))
    try:
        return _refine(rig, desired, current.detach().clone(), edits, prev_keys, ref, idx, wu, ws, wb, propagate,
                       max_iter, tolerance, history_size, progress)
    finally:
        torch.set_num_threads(old_threads)


def _refine(rig, desired, current, edits, prev_keys, ref, idx, wu, ws, wb, propagate, max_iter, tolerance,
            history_size, progress) -> RefinementResult:
    from tqdm.auto import tqdm

    start = time.perf_counter()
    n_frames = current.shape[0]
    keys = sorted(prev_keys | set(edits) | {0})
    new = current.clone()
    delta = torch.zeros_like(current)
    for f, vals in edits.items():
        for i, v in vals.items():
            new[f, i] = v
        delta[f] = new[f] - current[f]
    spans = touched_spans(n_frames, keys, edits)
    alpha = keyframe_alpha(n_frames, keys, device=current.device).to(rig.dtype)
    desired = desired.clone()
    if propagate and edits:  # the edited keyframes' desired meshes move with their edits too
        ef = torch.tensor(sorted(edits), device=current.device)
        with torch.no_grad():
            desired[ef] += rig.forward(new[ef]).vertices - rig.forward(current[ef]).vertices
    energy = RecoveryEnergy(rig, ref)
    iters: List[int] = []
    recomputed: List[int] = []
    for a, b in tqdm(spans, desc="refine spans", unit="span", disable=not progress, leave=False):
        free = torch.arange(a + 1, min(b, n_frames), device=current.device)
        al = alpha[free]
        d_b = delta[b] if b < n_frames else torch.zeros_like(delta[a])
        blend = al[:, None] * delta[a] + (1 - al[:, None]) * d_b  # (n, P): the edits blended by alpha
        guess = current[free] + blend
        guess = torch.maximum(torch.minimum(guess, rig.upper), rig.lower)
        if propagate:
            with torch.no_grad():
                moved = rig.forward(guess).vertices - rig.forward(current[free]).vertices
            desired[free] = desired[free] + moved
        nxt = new[b] if b < n_frames else None
        new[free], it = _solve_span(rig, energy, desired[free], guess, new[a], nxt, al, idx, wu, ws, wb, max_iter,
                                    tolerance, history_size)
        iters.append(it)
        recomputed += free.tolist()
    return RefinementResult(new.detach(), desired, sorted(recomputed), keys, sorted(edits), spans, iters,
                            time.perf_counter() - start)


def _solve_span(rig, energy: RecoveryEnergy, desired: torch.Tensor, guess: torch.Tensor, left: torch.Tensor,
                right: Optional[torch.Tensor], alpha: torch.Tensor, idx: torch.Tensor, wu: float, ws: float,
                wb: float, max_iter: int, tolerance: float, history_size: int) -> Tuple[torch.Tensor, int]:
    """Solve the ``n`` free frames of one span jointly; returns ``((n, P) params, iterations)``."""
    from ..rig.rig import Rig

    n, n_s = guess.shape[0], len(idx)
    scale = rig.param_scale[idx].to(rig.dtype)
    bounds = SoftBounds(rig.lower[idx], rig.upper[idx], torch.ones_like(scale), margin_scale=scale)
    held = guess.detach()  # parameters not solved follow the blended edit
    held_cols = torch.ones(rig.n_params, dtype=torch.bool, device=guess.device)
    held_cols[idx] = False
    # the quadratic form fixes the held morph weights: use it only where they do not vary in the span
    morph_held = [p for p in getattr(rig, "_morph_param", torch.zeros(0, dtype=torch.long)).tolist()
                  if held_cols[p]]
    fast = isinstance(rig, Rig) and all(bool((held[:, p] == held[0, p]).all()) for p in morph_held)
    skinned = SkinnedVertexTerm(rig, held[0], idx, desired, energy.length) if fast else None
    frames = slice(0, n)
    w_s = (ws * alpha).to(rig.dtype)
    w_b = (wb * (1 - alpha)).to(rig.dtype)
    if right is None:
        w_b = torch.zeros_like(w_b)
        right = left  # unused (weight 0)

    def full(z: torch.Tensor) -> torch.Tensor:
        return held.index_copy(1, idx, bounds.to_params(z))

    def total(p: torch.Tensor) -> torch.Tensor:
        if skinned is not None:
            em, joints = skinned(p, frames)
            out = RigOutput(None, joints)
        else:
            out = rig.forward(p, active=idx)
            em = None
        t = energy.terms(out, p, desired, em=em)
        prev = torch.cat([left[None], p[:-1]])
        nxt = torch.cat([p[1:], right[None]])
        es = ((p - prev) / energy.scale).pow(2).sum(-1)
        eb = ((p - nxt) / energy.scale).pow(2).sum(-1)
        return (t["Em"] + wu * t["Eu"]).sum() + (w_s * es).sum() + (w_b * eb).sum()

    z0 = bounds.to_free(guess[:, idx]).detach()
    metric = torch.stack([_gauss_newton_metric(rig, energy, skinned, held[i], z0[i], idx, bounds, wu,
                                               float(w_s[i] + w_b[i])) for i in range(n)])  # (n, S, S)
    u = torch.zeros(n, n_s, dtype=rig.dtype, device=guess.device, requires_grad=True)

    def closure():
        opt.zero_grad()
        e = total(full(z0 + (metric @ u[..., None])[..., 0]))
        e.backward()
        return e

    opt = torch.optim.LBFGS([u], lr=1.0, max_iter=max_iter, history_size=history_size, tolerance_grad=1e-10,
                            tolerance_change=tolerance * n, line_search_fn="strong_wolfe")
    opt.step(closure)
    state = opt.state[opt._params[0]]
    with torch.no_grad():
        p = full(z0 + (metric @ u.detach()[..., None])[..., 0])
    return p, int(state.get("n_iter", 0))


def _gauss_newton_metric(rig, energy, skinned, held_row, z0, idx, bounds, wu, w_t) -> torch.Tensor:
    """``T (S, S)`` with ``T^T H T = I`` for one frame's Gauss-Newton matrix ``H`` (as in recovery)."""
    h = 1e-3 * rig.param_scale[idx].to(rig.dtype)
    p = held_row.expand(len(idx) + 1, -1).index_copy(1, idx, bounds.to_params(_stencil(z0, h, idx)))
    return whitening_metric(rig, energy, skinned, p, h, wu, max(w_t, 1e-6))
