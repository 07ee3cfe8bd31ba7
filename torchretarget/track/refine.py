"""Correcting tracked key-points at a few frames, propagated to the neighbouring frames (issue 6, item 5).

The 2D counterpart of :mod:`torchretarget.recover.refine`: the user moves key-points at some frames;
each corrected frame becomes a **keyframe** (frame 0 always is, and so are earlier keyframes), held
exactly: the corrected points take their new positions, the others keep theirs. Between consecutive
keyframes ``a < b`` each frame ``f`` moves by the corrections' displacements blended with the
thesis's temporal distance ratio

    ``alpha_f = (b - f) / (b - a)``:   ``x'_f = x_f + alpha_f * D_a + (1 - alpha_f) * D_b``

(``D_k`` the correction at keyframe ``k``, zero where a key-point was not corrected). After the last
keyframe ``a`` the correction fades out, ``alpha_f = (F - f) / (F - a)``: carrying it forward whole
(as this module first did) moved every later frame of the README demo by 27 px when true positions
were given at frames 34 and 36, and raised the clip's mean error from 1.08 % to 1.19 %; a correction
says where the tracker was wrong at that frame, not that it stays wrong by as much. With confidences
(a capture's), the fade is further scaled by ``1 - confidence`` of each later key-point: where the
tracker is sure of itself it has recovered (the synthetic walk's r_hip, 8 px off at frames 2-3 where the
silhouette changed and right again from frame 5, was pulled 5 px off at frame 4 by the plain fade).
Frames outside the
spans next to a corrected keyframe are returned unchanged. Corrected points get confidence 1.

Convention: pixel coordinates of the source frames, x right, y down; frames 0-based.
"""
from __future__ import annotations

import difflib
import math
from typing import Iterable, List, Mapping, NamedTuple, Optional, Sequence

import torch

from ..core.checks import as_tensor, check_finite, check_shape
from ..core.errors import InputError
from ..recover.refine import keyframe_alpha, touched_spans
from .result import CaptureResult


class KeypointRefinement(NamedTuple):
    """What :func:`refine_keypoints` returns.

    Attributes:
        keypoints: ``(F, K, 2)`` corrected and propagated key-points.
        confidence: ``(F, K)`` the input's, 1 at the corrected points (None if none was given).
        recomputed: sorted frames that moved by propagation (keyframes excluded).
        keyframes: sorted frames held exactly.
        capture: the input :class:`~torchretarget.track.result.CaptureResult` with ``keypoints`` and
            ``confidence`` replaced (None when plain key-points were given).
    """

    keypoints: torch.Tensor
    confidence: Optional[torch.Tensor]
    recomputed: List[int]
    keyframes: List[int]
    capture: Optional[CaptureResult]


def refine_keypoints(capture, corrections: Mapping[int, Mapping[str, Sequence[float]]], *,
                     keypoint_names: Optional[Sequence[str]] = None, confidence=None,
                     previous_keyframes: Iterable[int] = (), image_size: Optional[Sequence[int]] = None
                     ) -> KeypointRefinement:
    """Apply key-point corrections ``{frame: {name: [x, y]}}`` and blend them into the neighbouring frames.

    Args:
        capture: a :class:`~torchretarget.track.result.CaptureResult`, or key-points ``(F, K, 2)``.
        corrections: ``{frame: {keypoint_name: [x, y]}}``, 0-based frames, pixels.
        keypoint_names: the K names (required with plain key-points; taken from the capture otherwise).
        confidence: ``(F, K)`` with plain key-points (optional).
        previous_keyframes: frames held by earlier corrections (frame 0 always is).
        image_size: ``(W, H)``; when given, corrected positions outside the image are refused.

    Returns:
        :class:`KeypointRefinement`.

    Raises:
        InputError: an unknown key-point name, a frame out of range, a position that is not two finite
            numbers (or lies outside the image), key-points of the wrong shape.
    """
    if isinstance(capture, CaptureResult):
        kp = capture.keypoints
        names = list(capture.keypoint_names)
        conf = capture.confidence
    else:
        kp = as_tensor(capture, "keypoints")
        if keypoint_names is None:
            raise InputError("keypoint_names: required with plain key-points, got None")
        names = list(keypoint_names)
        conf = None if confidence is None else as_tensor(confidence, "confidence")
    kp = kp.to(torch.float64) if not kp.is_floating_point() else kp
    dims = check_shape(kp, "keypoints", ("F", len(names), 2))
    check_finite(kp, "keypoints")
    n_frames = dims["F"]
    if conf is not None:
        check_shape(conf, "confidence", (n_frames, len(names)))
    if not isinstance(corrections, Mapping) or not corrections:
        raise InputError("corrections: expected a non-empty mapping {frame: {keypoint: [x, y]}}, got "
                         f"{corrections!r}")
    delta = torch.zeros_like(kp)
    new = kp.clone()
    new_conf = None if conf is None else conf.clone()
    edited = set()
    for frame, points in corrections.items():
        try:
            f = int(frame)
        except (TypeError, ValueError):
            raise InputError(f"corrections: frame {frame!r} is not an integer frame index") from None
        if not 0 <= f < n_frames:
            raise InputError(f"corrections: frame {f} is out of range: the capture has {n_frames} frames "
                             f"(0..{n_frames - 1})")
        if not isinstance(points, Mapping) or not points:
            raise InputError(f"corrections[{f}]: expected a non-empty mapping {{keypoint: [x, y]}}, got {points!r}")
        for name, xy in points.items():
            if name not in names:
                close = difflib.get_close_matches(str(name), names, n=3, cutoff=0.5)
                hint = f" (similar: {', '.join(close)})" if close else f" (the capture has {', '.join(names)})"
                raise InputError(f"corrections[{f}]: no key-point named {name!r}{hint}")
            try:
                x, y = (float(v) for v in xy)
            except (TypeError, ValueError):
                raise InputError(f"corrections[{f}].{name}: expected [x, y], got {xy!r}") from None
            if not (math.isfinite(x) and math.isfinite(y)):
                raise InputError(f"corrections[{f}].{name}: expected finite [x, y], got {xy!r}")
            if image_size is not None and not (0 <= x <= image_size[0] and 0 <= y <= image_size[1]):
                raise InputError(f"corrections[{f}].{name}: [{x:g}, {y:g}] is outside the {image_size[0]}x"
                                 f"{image_size[1]} image")
            k = names.index(name)
            new[f, k] = torch.tensor([x, y], dtype=kp.dtype, device=kp.device)
            if new_conf is not None:
                new_conf[f, k] = 1.0
            edited.add(f)
        delta[f] = new[f] - kp[f]
    prev = set()
    for k in previous_keyframes:
        if not 0 <= int(k) < n_frames:
            raise InputError(f"previous_keyframes: frame {k!r} is out of range: the capture has {n_frames} frames")
        prev.add(int(k))
    keys = sorted(prev | edited | {0})
    alpha = keyframe_alpha(n_frames, keys, device=kp.device).to(kp.dtype)
    recomputed: List[int] = []
    for a, b in touched_spans(n_frames, keys, edited):
        free = torch.arange(a + 1, min(b, n_frames), device=kp.device)
        if b < n_frames:
            al, d_b = alpha[free][:, None, None], delta[b]
        else:  # after the last keyframe the correction fades out along the tracked motion
            al, d_b = ((n_frames - free).to(kp.dtype) / (n_frames - a))[:, None, None], torch.zeros_like(delta[a])
            if conf is not None:  # and is not carried onto key-points the tracker is sure of
                al = al * (1 - conf[free].to(kp.dtype).clamp(0, 1))[:, :, None]
        new[free] = kp[free] + al * delta[a] + (1 - al) * d_b
        recomputed += free.tolist()
    cap = capture._replace(keypoints=new, confidence=new_conf) if isinstance(capture, CaptureResult) else None
    return KeypointRefinement(new, new_conf, sorted(recomputed), keys, cap)
