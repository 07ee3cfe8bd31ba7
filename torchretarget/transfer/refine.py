"""Mesh-level keyframe propagation: motion transfer re-run with E5 and E6 (thesis eq. 3.10-3.11).

After the user edits keyframes, the desired meshes of the frames between keyframes are solved again
so that each frame ``f`` is pulled towards its previous frame with ``w5 * alpha_f`` (E5) and towards
its next frame with ``w6 * (1 - alpha_f)`` (E6), ``alpha_f = (b - f) / (b - a)`` between the
keyframes ``a < b`` (:func:`torchretarget.recover.refine.keyframe_alpha`); the keyframes' meshes are
the edited rig's meshes, held.

How: Gauss-Seidel sweeps over each touched span, alternately forwards and backwards, each frame a
:meth:`~torchretarget.transfer.DeformationTransfer.solve_frame` with its current neighbours, until
no vertex moves more than ``tolerance`` times the target's bounding-box diagonal. Each frame solve is
a back-substitution with a cached factorization (with ``w5 = w6`` the temporal weight
``w5 alpha + w6 (1 - alpha)`` is the same for every frame: one factorization), whereas a joint solve
of the span would need a new factorization ``n`` times larger; the sweeps converge in a handful of
passes because ``E1..E4`` anchor each frame to its source pose.

Convention: vertices ``(F, V, 3)`` in file units; frames 0-based.
"""
from __future__ import annotations

from typing import Iterable, List, Mapping, NamedTuple, Tuple

import torch

from ..core.checks import as_tensor, check_finite, check_shape
from ..core.errors import ConvergenceError, InputError
from ..recover.refine import keyframe_alpha, touched_spans
from .deformation_transfer import DeformationTransfer


class TransferRefinement(NamedTuple):
    """What :func:`refine_transfer` returns.

    Attributes:
        desired: ``(F, Vt, 3)`` float64 desired meshes (keyframes = the given meshes; untouched
            spans identical to the input).
        recomputed: sorted frames solved again.
        keyframes: sorted keyframes.
        sweeps: passes made per span, in span order.
        spans: ``(a, b)`` spans solved (``b = F``: the tail after the last keyframe).
    """

    desired: torch.Tensor
    recomputed: List[int]
    keyframes: List[int]
    sweeps: List[int]
    spans: List[Tuple[int, int]]


def refine_transfer(transfer: DeformationTransfer, source_poses, desired, keyframe_meshes: Mapping[int, object], *,
                    previous_keyframes: Iterable[int] = (), max_sweeps: int = 50, tolerance: float = 1e-5,
                    progress: bool = False) -> TransferRefinement:
    """Re-solve the desired target meshes next to edited keyframes with E5 and E6.

    Args:
        transfer: the :class:`DeformationTransfer` of the original run (weights ``w5``, ``w6``).
        source_poses: ``(F, Vs, 3)`` the source animation.
        desired: ``(F, Vt, 3)`` the current desired target meshes.
        keyframe_meshes: ``{frame: (Vt, 3)}`` the edited keyframes' meshes (e.g. the rig's mesh of
            the edited parameters).
        previous_keyframes: other held frames (frame 0 always is).
        max_sweeps: passes per span before giving up.
        tolerance: convergence threshold, a fraction of the target's bounding-box diagonal.
        progress: show a progress bar over the spans.

    Returns:
        :class:`TransferRefinement`.

    Raises:
        InputError: shapes that disagree, a keyframe out of range.
        ConvergenceError: a span that still moves after ``max_sweeps`` passes.
    """
    from tqdm.auto import tqdm

    vs, vt = transfer.source_reference.shape[0], transfer.target_reference.shape[0]
    src = as_tensor(source_poses, "source_poses").double()
    n = check_shape(src, "source_poses", ("F", vs, 3))["F"]
    cur = as_tensor(desired, "desired").double().clone()
    check_shape(cur, "desired", (n, vt, 3))
    check_finite(cur, "desired")
    edited = []
    for f, mesh in keyframe_meshes.items():
        f = int(f)
        if not 0 <= f < n:
            raise InputError(f"keyframe_meshes: frame {f} is out of range: the clip has {n} frames (0..{n - 1})")
        m = as_tensor(mesh, f"keyframe_meshes[{f}]").double()
        check_shape(m, f"keyframe_meshes[{f}]", (vt, 3))
        check_finite(m, f"keyframe_meshes[{f}]")
        cur[f] = m
        edited.append(f)
    prev = set()
    for k in previous_keyframes:
        if not 0 <= int(k) < n:
            raise InputError(f"previous_keyframes: frame {k!r} is out of range: the clip has {n} frames")
        prev.add(int(k))
    keys = sorted(prev | set(edited) | {0})
    alpha = keyframe_alpha(n, keys)
    diag = float((transfer.target_reference.max(0).values - transfer.target_reference.min(0).values).norm())
    spans = touched_spans(n, keys, edited)
    sweeps, recomputed = [], []
    for a, b in tqdm(spans, desc="refine transfer", unit="span", disable=not progress, leave=False):
        frames = list(range(a + 1, min(b, n)))
        for s in range(1, max_sweeps + 1):
            moved = 0.0
            for f in (frames if s % 2 else frames[::-1]):
                nxt = cur[f + 1] if f + 1 < n and b < n else None
                al = float(alpha[f]) if nxt is not None else 1.0
                new = transfer.solve_frame(src[f], previous=cur[f - 1], next=nxt, alpha=al)
                moved = max(moved, float((new - cur[f]).norm(dim=-1).max()))
                cur[f] = new
            if moved <= tolerance * diag:
                break
        else:
            raise ConvergenceError(f"refine_transfer: span {a}..{b} still moves {moved / diag:.3g} of the diagonal "
                                   f"after max_sweeps={max_sweeps} passes (raise max_sweeps or tolerance)")
        sweeps.append(s)
        recomputed += frames
    return TransferRefinement(cur, sorted(recomputed), keys, sweeps, spans)
