"""Key-point tracking through a clip by shape-context matching and thin-plate splines.

Section II of the cartoon paper: the user marks key-points on frame 0 only; each consecutive pair
of contours is matched with shape context, a TPS ``F`` is fitted to the matches (equation (1)), and
the key-points are carried by it from frame to frame. A pure chain drifts on long clips, so each
frame is also matched directly against an anchor (frame 0, or the latest well-tracked keyframe)
and the two estimates are fused, weighted by how well each match went.
"""
from __future__ import annotations

import math
from typing import Dict, List, Mapping, Optional, Sequence, Union

import numpy as np
import torch

from ..core.checks import as_tensor, check_finite, check_shape
from ..core.errors import InputError, warn
from .result import CaptureResult

_MATCH_KEYS = ("n_radial", "n_angular", "r_inner", "r_outer", "rotation_invariant", "method", "outlier_cost",
               "locality", "sinkhorn_epsilon", "sinkhorn_iterations", "regularization", "backend")


def _match_quality(cost: torch.Tensor, inliers: torch.Tensor) -> torch.Tensor:
    """A [0, 1] score of a contour match: many inliers and a low mean chi-square cost."""
    return inliers.clamp(0, 1) * torch.exp(-cost / 0.15)


def _frame_name(names: Optional[Sequence[str]], i: int) -> str:
    return f"frame {i} ({names[i]})" if names is not None else f"frame {i}"


def _contour_gaps(warped: torch.Tensor, dst: torch.Tensor) -> torch.Tensor:
    """``(B, N)``: distance from each warped src contour point to the nearest dst contour point."""
    return torch.cdist(warped, dst).amin(2)


def _local_weights(points: torch.Tensor, src: torch.Tensor, scale: float, sigma: float = 0.1) -> torch.Tensor:
    """``(K, N)`` Gaussian weights (sigma ``sigma * scale``) of src contour points around each key-point;
    rows sum to 1."""
    w = torch.exp(-torch.cdist(points, src).square() / (2 * (sigma * scale) ** 2))
    return w / w.sum(1, keepdim=True).clamp_min(1e-12)


def _laid_on(warped: torch.Tensor, dst: torch.Tensor) -> torch.Tensor:
    """``(B, N, 2)``: how far each warped src contour point is from the dst contour, as a displacement onto
    its nearest point there.

    The match's spline is stiff (regulariser 1, so that noisy matches do not bend it) and explains the
    contour only on average; an interior key-point then follows the motion of the whole shape, not of the
    part around it (char6's torso stayed 16 px low while the head lifted). Carried key-points are therefore
    moved by these displacements too, averaged with Gaussian weights (sigma ``_CARRY_SIGMA`` of the
    diagonal) of the contour points around each (``_local_weights``). A displacement longer than
    ``_LAID_ON_LIMIT`` of the diagonal is left out (0): that warped point has no counterpart near it (a limb
    crossed the body, the outline there vanished), and its nearest point belongs to another part."""
    from ..contour.geometry import nearest_on_contour
    laid = nearest_on_contour(warped, dst) - warped
    far = laid.norm(dim=-1, keepdim=True) > _LAID_ON_LIMIT * _bbox_diagonal(dst)[:, None, None]
    return torch.where(far, torch.zeros_like(laid), laid)


def check_parents(parents: Mapping[str, Optional[str]], names: Sequence[str], where: str = "parents") -> None:
    """A skeleton over the key-points ``names``: a parent (or None) for each, parents among them, no other
    names (the one check of the tracker and of a config's ``source.skeleton``, whose key ``where`` names)."""
    from ..core.skeleton import skeleton_order

    skeleton_order(parents, where, names=names, what="key-point")


def _bone_pairs(parents: Optional[Mapping[str, Optional[str]]], names: List[str], keypoints: torch.Tensor):
    """``[(child, parent)]`` index pairs of the skeleton's bones that have a length on frame 0, and their
    lengths (joints that share a place, like a root on a hip, are left out)."""
    if parents is None:
        return [], []
    check_parents(parents, names)
    pairs, lengths = [], []
    for n in names:
        if parents[n] is None:
            continue
        k, p = names.index(n), names.index(parents[n])
        length = float((keypoints[k] - keypoints[p]).norm())
        if length > 1e-6:
            pairs.append((k, p))
            lengths.append(length)
    return pairs, lengths


def _hold_bones(points: torch.Tensor, var: torch.Tensor, pairs, lengths, tolerance: float,
                iterations: int = 3) -> torch.Tensor:
    """Key-points moved so that each bone's length stays within ``tolerance`` (a fraction) of its frame-0
    length; each bone's correction is shared by its two ends in proportion to their variances (the less
    certain end moves more); a bone off its length by more than ``_BONE_LOST`` is left alone (one end was
    lost, and holding the bone would drag the other end after it). A few Gauss-Seidel sweeps of position-based constraint projection, in plain
    Python floats (16 joints: far cheaper than tensor ops)."""
    x = points.detach().double().numpy().copy()
    v = var.detach().double().numpy()
    for _ in range(iterations):
        for (k, p), length in zip(pairs, lengths):
            d = x[k] - x[p]
            n = float(np.hypot(d[0], d[1]))
            lo, hi = length * (1 - tolerance), length * (1 + tolerance)
            if n < 1e-9 or lo <= n <= hi or abs(n - length) > _BONE_LOST * length:
                continue
            c = (n - (hi if n > hi else lo)) / n * d
            total = v[k] + v[p]
            share = v[k] / total if total > 0 else 0.5
            x[k] -= share * c
            x[p] += (1 - share) * c
    return torch.from_numpy(x).to(points.dtype)


def track_contours(contours: torch.Tensor, masks: torch.Tensor, keypoints: torch.Tensor, *,
                   keypoint_names: Optional[Sequence[str]] = None, frame_names: Optional[Sequence[str]] = None,
                   anchor: str = "first", anchor_weight: float = 0.5, keep_inside: bool = True,
                   min_confidence: float = 0.3, keyframe_quality: float = 0.6, progress: bool = False,
                   parents: Optional[Mapping[str, Optional[str]]] = None, bone_tolerance: float = 0.0,
                   **match_options) -> CaptureResult:
    """Track key-points given per-frame contours and masks (the stage after contour extraction).

    Each frame's key-points have two estimates: the chain (the previous frame's key-points carried
    by the consecutive match) and, with an anchor, the anchor frame's key-points carried by a
    direct match. They are fused per key-point by inverse variance: each estimate's variance is the
    squared local residual of its match around that key-point (how well the warp explains the
    contour there: the distance from each warped src contour point to the nearest dst contour point,
    averaged with Gaussian weights, sigma 0.1 diagonal, of the src point's distance to the
    key-point; the anchor's inflated by ``_ANCHOR_INFLATION``) plus the variance its starting points
    already carried
    (the chain's grows frame after frame, so drift hands over to a good anchor match; the anchor's
    is that of the anchor frame). An anchored estimate is rejected for a key-point where it
    disagrees with the chain by more than three joint standard deviations, and for the whole frame
    where its spline bends ``_BEND_RATIO`` times more than the chain's splines since the anchor did.

    Args:
        contours: ``(F, N, 2)`` outer contours, counter-clockwise as seen on screen.
        masks: ``(F, H, W)`` bool silhouettes (for keeping key-points inside and for confidence).
        keypoints: ``(K, 2)`` key-points on frame 0. Those outside the first silhouette by at most
            2 % of its bounding-box diagonal are moved onto it with a warning that names them.
        keypoint_names: K names (default ``kp0``...).
        parents: the key-points' skeleton, name -> parent name (None for the root), e.g.
            ``read_animated_drawing(folder).parents``. Each frame's key-points are then moved so that every
            bone keeps its frame-0 length within ``bone_tolerance`` (the correction shared by the bone's
            ends in proportion to their variances): interior key-points, which the contour pins down only
            loosely, are held by their neighbours.
        bone_tolerance: the fraction by which a bone may stretch or shrink before it is corrected (0: rigid
            bones; raise it for squash and stretch).
        frame_names: F names used in warnings.
        anchor: ``"none"`` (chain only), ``"first"`` (also match every frame from frame 2 on against frame 0;
            on frame 1 that match is the chain's own) or
            ``"keyframes"`` (against the latest keyframe: a frame whose key-points all tracked with a
            standard deviation under 1 % of the diagonal and whose consecutive match had quality
            >= ``keyframe_quality``, and at least 4 frames before).
        anchor_weight: prior weight of the anchored estimate (0 = chain only; 0.5 = by variance alone).
        keep_inside: project key-points that leave the silhouette back onto it.
        min_confidence: frames where some key-point's confidence falls below this are warned about,
            naming those key-points.
        **match_options: passed to :func:`torchretarget.match.shape_match.match_shapes`;
            ``regularization`` defaults to ``TRACK_REGULARIZATION`` (constant 1, not annealed).

    Returns:
        :class:`~torchretarget.track.result.CaptureResult`.

    Convention: pixel coordinates, x right, y down.
    """
    from ..contour.geometry import distance_to_silhouette, inside, project_inside
    from ..match.shape_match import match_shapes
    from ..warp.tps import TPS, bending_energy, tps_transform

    unknown = set(match_options) - set(_MATCH_KEYS)
    if unknown:
        raise TypeError(f"track_contours: unknown matching options {sorted(unknown)}")
    match_options.setdefault("regularization", TRACK_REGULARIZATION)
    dims = check_shape(contours, "contours", ("F", "N", 2))
    check_shape(masks, "masks", (dims["F"], None, None))
    keypoints = as_tensor(keypoints, "keypoints", dtype=contours.dtype)
    check_shape(keypoints, "keypoints", ("K", 2))
    check_finite(keypoints, "keypoints")
    if anchor not in ("none", "first", "keyframes"):
        raise InputError(f"anchor: expected 'none', 'first' or 'keyframes', got {anchor!r}")
    F, K = dims["F"], keypoints.shape[0]
    names = list(keypoint_names) if keypoint_names is not None else [f"kp{i}" for i in range(K)]
    if len(names) != K:
        raise InputError(f"keypoint_names: expected {K} names, got {len(names)}")

    if not 0.0 <= bone_tolerance < 1.0:
        raise InputError(f"bone_tolerance: expected a fraction in [0, 1), got {bone_tolerance}")
    diag = _bbox_diagonal(contours)  # (F,)
    keypoints = _keypoints_onto_silhouette(masks[0], keypoints, names, float(diag[0]),
                                           _frame_name(frame_names, 0))
    bones, bone_lengths = _bone_pairs(parents, names, keypoints)
    _warn_abrupt_changes(masks, contours, frame_names)
    # All consecutive pairs in one batched match: frame f -> f+1.
    step = match_shapes(contours[:-1], contours[1:], **match_options)
    step_q = _match_quality(step.cost, step.inlier_fraction)
    step_bend = bending_energy(step.tps)
    step_gap = _contour_gaps(step.warped, contours[1:])
    step_laid = _laid_on(step.warped, contours[1:])

    like = dict(dtype=contours.dtype, device=contours.device)
    kps = torch.empty(F, K, 2, **like)
    conf = torch.ones(F, K, **like)
    sigma, gap, expected, share = (torch.zeros(F, K, **like) for _ in range(4))
    kps[0] = keypoints
    var = torch.zeros(F, K, **like)  # squared pixels; 0 at frame 0 (given)
    failed: List[int] = []
    anchor_match = None
    if anchor == "first" and F > 2:
        # frames 2..: on frame 1 the anchor's match (0 -> 1) is the chain's own, a second copy of the same
        # evidence (fused, it would halve the variance and zero the spread), so it is skipped as with keyframes
        anchor_match = match_shapes(contours[:1].expand(F - 2, -1, -1), contours[2:], **match_options)
        anchor_q = _match_quality(anchor_match.cost, anchor_match.inlier_fraction)
        anchor_bend = bending_energy(anchor_match.tps)
        # everything of the frame-0 anchor at once: its estimates and their local residuals
        anchored_all = tps_transform(anchor_match.tps, kps[:1].expand(F - 2, -1, -1)) + \
            _local_weights(kps[0], contours[0], float(diag[0]), _CARRY_SIGMA) @ _laid_on(anchor_match.warped, contours[2:])
        res_a_all = _contour_gaps(anchor_match.warped, contours[2:]) @ \
            _local_weights(kps[0], contours[0], float(diag[0])).T  # (F-2, K)
    key_index = 0  # the anchor frame
    chain_bend = 0.0  # bending of the consecutive splines since the anchor frame
    floor = 0.25  # pixels: the contour's own sampling noise, so that no estimate is taken as exact
    iterator = range(1, F)
    if progress:
        from tqdm.auto import tqdm
        iterator = tqdm(iterator, desc="tracking", unit="frame", leave=False)
    for f in iterator:
        chain = tps_transform(TPS(*(t[f - 1:f] for t in step.tps)), kps[f - 1:f])[0] + \
            _local_weights(kps[f - 1], contours[f - 1], float(diag[f]), _CARRY_SIGMA) @ step_laid[f - 1]
        scale = float(diag[f])
        res_c = _local_weights(kps[f - 1], contours[f - 1], scale) @ step_gap[f - 1]
        var_c = var[f - 1] + res_c.square() + floor ** 2
        q_chain = float(step_q[f - 1])
        chain_bend += float(step_bend[f - 1])
        estimate, var_f, q_anchor = chain, var_c, 0.0
        spread = None
        anchored = None
        if anchor == "first" and f >= 2:
            q_anchor, bend_a = float(anchor_q[f - 2]), float(anchor_bend[f - 2])
            anchored, res_a = anchored_all[f - 2], res_a_all[f - 2]
        elif anchor == "keyframes" and key_index < f - 1:
            m_a = match_shapes(contours[key_index:key_index + 1], contours[f:f + 1], **match_options)
            q_anchor, bend_a = float(_match_quality(m_a.cost, m_a.inlier_fraction)[0]), float(bending_energy(m_a.tps)[0])
            anchored = tps_transform(m_a.tps, kps[key_index][None])[0] + \
                _local_weights(kps[key_index], contours[key_index], scale, _CARRY_SIGMA) @ \
                _laid_on(m_a.warped, contours[f:f + 1])[0]
            res_a = _local_weights(kps[key_index], contours[key_index], scale) @ \
                _contour_gaps(m_a.warped, contours[f:f + 1])[0]
        if anchored is not None and anchor_weight > 0 and q_anchor > 0.05 and bend_a <= _BEND_RATIO * chain_bend + 1e-9:
            var_a = var[key_index] + _ANCHOR_INFLATION * (res_a.square() + floor ** 2)
            spread = (chain - anchored).norm(dim=-1)
            prior = anchor_weight / max(1.0 - anchor_weight, 1e-12)  # 1 at the default 0.5
            w_a = prior / var_a
            w_a = torch.where(spread.square() > 9.0 * (var_a + var_c), torch.zeros_like(w_a), w_a)
            w_c = 1.0 / var_c
            w = w_a / (w_a + w_c)
            share[f] = w
            estimate = (1 - w)[:, None] * chain + w[:, None] * anchored
            var_f = 1.0 / (w_a + w_c)
        else:
            q_anchor, spread = 0.0, None
        quality = max(q_chain, q_anchor)
        if quality < 0.05:
            # Neither match is usable (e.g. the silhouette's topology changed): hold the key-points.
            warn(f"{_frame_name(frame_names, f)}: contour match failed (quality {quality:.2f}); "
                 "key-points held from the previous frame")
            estimate = kps[f - 1].clone()
            var_f = var[f - 1] + (0.05 * scale) ** 2
            failed.append(f)
        if bones:
            estimate = _hold_bones(estimate, var_f, bones, bone_lengths, bone_tolerance)
        out_dist = torch.zeros(K, **like)
        if keep_inside and not bool(inside(masks[f:f + 1], estimate[None]).all()):
            out_dist = distance_to_silhouette(masks[f:f + 1], estimate[None])[0].to(contours.dtype)
            estimate = project_inside(masks[f:f + 1], estimate[None])[0]
        sigma[f] = var_f.sqrt()
        gap[f] = spread if spread is not None else sigma[f]  # no second estimate: its spread is unknown
        expected[f] = expected_error(100 * sigma[f] / scale, 100 * gap[f] / scale)
        c = torch.exp(-expected[f] / _CONFIDENCE_SCALE) * torch.exp(-out_dist / (0.02 * scale))
        conf[f] = (c * quality if f in failed else c).clamp(0, 1)
        kps[f] = estimate
        var[f] = var_f
        if (anchor == "keyframes" and f - key_index >= 4 and q_chain >= keyframe_quality
                and float(var_f.max().sqrt()) < 0.01 * scale):
            key_index, chain_bend = f, 0.0
    low = [f for f in range(1, F) if float(conf[f].min()) < min_confidence and f not in failed]
    if low:
        def weak(f: int) -> str:
            ks = [k for k in range(K) if float(conf[f, k]) < min_confidence]
            shown = ", ".join(f"{names[k]} {float(conf[f, k]):.2f}" for k in ks[:4]) + (" ..." if len(ks) > 4 else "")
            return f"{_frame_name(frame_names, f)} ({shown})"
        shown = "; ".join(weak(f) for f in low[:5]) + (" ..." if len(low) > 5 else "")
        warn(f"{len(low)} frame(s) with key-points tracked at low confidence (< {min_confidence}): {shown}")
    return CaptureResult(keypoints=kps, confidence=conf, keypoint_names=names,
                         frames=list(frame_names) if frame_names is not None else [str(i) for i in range(F)],
                         contours=contours, masks=masks, matches=step.indices, match_cost=step.cost,
                         failed=sorted(set(failed) | set(low)), sigma=sigma, spread=gap, expected_error=expected,
                         anchor_share=share)


# The TPS regulariser of tracking, constant over the rounds (in units of the mean squared point
# distance): annealing it to 0.01, as for matching two shapes, lets consecutive splines overfit the
# contour and the chain drift (measured on the drawn clips, char1: max error 9.0 % annealed, 4.9 %
# constant at 1). 1 rather than 2 on the calibrated harness (moderate, paper, same clips): mean and max
# lower on all six drawings (char2 0.69 / 3.35 -> 0.57 / 2.49 %, char4 0.71 / 2.60 -> 0.58 / 1.99);
# 2 was a little better on the pre-calibration motion, where limbs crossed the body.
TRACK_REGULARIZATION = (1.0, 1.0, 1.0)
# An anchored estimate's variance is its local residual's times this: across the large deformation
# between the anchor and a distant frame a spline can lay the contour right and still carry an
# interior key-point wrong, which the residual does not see. Measured on the drawn clips (true
# masks, max error % of the diagonal, factors 1 / 4 / 16 / 64): char1 6.40 / 5.14 / 4.30 / 4.02,
# char3 4.87 / 4.38 / 3.84 / 4.23, char4 9.81 / 9.62 / 10.27 / 11.88, char5 16.9 / - / 8.47 / -,
# char6 7.52 / 7.10 / 7.04 / 7.32; means within 0.1, last frames 0.13-0.27 up to 16.
_ANCHOR_INFLATION = 16.0
# The width (fraction of the diagonal) of the Gaussian weights by which carried key-points follow the
# contour's laid-on displacements (``_laid_on``). Measured on the drawn clips (moderate, paper, foreground
# masks, with the bone prior; mean / max %): char6 without 1.00 / 3.80, 0.05 0.84 / 3.35, 0.1 0.87 / 3.46,
# 0.2 0.92 / 3.62; char5 0.93 / 4.12, 0.78 / 3.79, 0.84 / 3.83, 0.89 / 3.94. (A second, softer spline
# through the laid-on contour, regulariser 0.1, did as well, 0.85 / 3.37 on char6, at four times the cost.)
_CARRY_SIGMA = 0.05
# Laid-on displacements longer than this (fraction of the diagonal) are left out of the carried shift. On the
# large harness motion (limbs crossing the body) char1's hip followed a vanished outline 18 % off (max
# 17.98 -> 11.99 % with the limit, mean 3.59 -> 3.24; plain 14.34); the moderate clips are unchanged to 0.01 %
# at 3 % or 4 %, the other large clips within 0.06 %.
_LAID_ON_LIMIT = 0.04
# A bone whose tracked length is off its frame-0 length by more than this fraction is not held: one of its
# ends is lost (limbs crossing), and the prior would drag the other after it. Large harness motion (mean / max
# %, without -> with): char3 3.10 / 21.54 -> 2.65 / 13.60 (its hip had followed a lost knee down the leg),
# char4 3.84 / 29.20 -> 3.57 / 23.59, char2 4.28 / 30.02 -> 4.61 / 30.02, char5 4.65 / 24.99 -> 4.58 / 25.68;
# moderate clips unchanged (at 0.10 char5's max rose 3.62 -> 3.83).
_BONE_LOST = 0.25
# (score, expected error in % of the diagonal) knots of the isotonic fit, from ``python scripts/eval_capture.py
# --variants moderate/paper moderate/flat large/paper large/flat --calibrate`` (24 region-harness clips, refitted
# after the frame-1 anchor skip; docs/matching.md has the clips and the figures).
_CALIBRATION = ((0.078, 0.06), (0.245, 0.201), (0.389, 0.329), (0.512, 0.409), (0.647, 0.541), (0.802, 0.664),
                (0.976, 0.747), (1.184, 1.156), (1.522, 1.934), (1.975, 3.126), (2.443, 3.391), (3.016, 4.199),
                (3.814, 5.583), (5.509, 6.307), (8.348, 6.307), (12.7, 6.307))
# confidence = exp(-expected error / this): 0.3 (the default min_confidence) at 3 % of the diagonal
_CONFIDENCE_SCALE = 3.0 / math.log(1 / 0.3)
_BEND_RATIO = 4.0  # an anchor spline bending this many times more than the chain's since the anchor is rejected
_EDGE_FRACTION = 0.02  # key-points this close outside the first silhouette (of its diagonal) are moved onto it


def _keypoints_onto_silhouette(mask: torch.Tensor, keypoints: torch.Tensor, names: List[str], diag: float,
                               frame: str) -> torch.Tensor:
    """Key-points marked just off the first silhouette moved onto it (with a warning naming each and its
    distance); farther ones refused."""
    from ..contour.geometry import distance_to_silhouette, project_inside

    dist = distance_to_silhouette(mask[None], keypoints[None])[0]
    limit = _EDGE_FRACTION * diag
    far = [f"{names[k]} at ({keypoints[k, 0]:.1f}, {keypoints[k, 1]:.1f}), {float(dist[k]):.1f} px off"
           for k in range(len(names)) if dist[k] > limit]
    if far:
        raise InputError(f"keypoints: expected points inside the first frame's silhouette ({frame}) or within "
                         f"{limit:.1f} px of it (2 % of its diagonal); outside: {', '.join(far)}")
    near = [k for k in range(len(names)) if dist[k] > 0]
    if not near:
        return keypoints
    moved = project_inside(mask[None], keypoints[None])[0]
    warn(f"keypoints: moved onto the first frame's silhouette ({frame}): "
         + ", ".join(f"{names[k]} ({float(dist[k]):.1f} px)" for k in near))
    return moved


def _warn_abrupt_changes(masks: torch.Tensor, contours: torch.Tensor, frame_names, limit: float = 0.25) -> None:
    """Warn where the silhouette's area or outline length jumps between frames: the usual sign of a
    topology change (limbs merging with the body, a gap closing), which contour matching cannot follow."""
    m = masks.detach().cpu()
    area = torch.from_numpy(np.count_nonzero(m.reshape(m.shape[0], -1).numpy(), axis=1)).double() \
        if m.dtype == torch.bool else m.flatten(1).sum(1).double()
    length = (contours - contours.roll(1, dims=1)).norm(dim=-1).sum(1).double()
    for f in range(1, masks.shape[0]):
        da = abs(float(area[f] / area[f - 1].clamp_min(1)) - 1)
        dl = abs(float(length[f] / length[f - 1].clamp_min(1e-9)) - 1)
        if max(da, dl) > limit:
            what = "area" if da >= dl else "outline length"
            warn(f"{_frame_name(frame_names, f)}: the silhouette's {what} changed by {100 * max(da, dl):.0f}% "
                 "from the previous frame (a topology change?); its key-points may be unreliable")


def error_score(sigma_pct: torch.Tensor, spread_pct: torch.Tensor) -> torch.Tensor:
    """The score the expected error is a monotone function of: the geometric mean of the tracked standard
    deviation and of the chain-anchor spread (both in % of the diagonal; +0.05 so that a zero spread does
    not zero the score). On the drawn-clip harness the spread ranks the true errors best (Spearman 0.58
    on the moderate clips), the deviation next (0.44); a least-squares fit of log error on both gave them
    equal weights (0.38, 0.39)."""
    return (sigma_pct.clamp_min(0) * (spread_pct.clamp_min(0) + 0.05)).sqrt()


def expected_error(sigma_pct: torch.Tensor, spread_pct: torch.Tensor) -> torch.Tensor:
    """The error to expect (% of the diagonal) of key-points tracked with these deviations and spreads: the
    isotonic fit of the true errors on :func:`error_score` over the harness clips (``_CALIBRATION``),
    interpolated linearly, extended past its last knot along the line through the origin and it."""
    x, y = np.asarray(_CALIBRATION, dtype=np.float64).T
    score = error_score(sigma_pct, spread_pct).detach().double().numpy()
    out = np.where(score > x[-1], score * (y[-1] / x[-1]), np.interp(score, x, y))
    return torch.from_numpy(out).to(sigma_pct.dtype)


def _bbox_diagonal(points: torch.Tensor) -> torch.Tensor:
    extent = points.amax(dim=1) - points.amin(dim=1)
    return extent.norm(dim=-1)


def track_keypoints(frames: Union[str, "torch.Tensor", Sequence], keypoints, *, keypoint_names=None,
                    n_points: int = 150, foreground: Optional[Dict] = None, progress: bool = False,
                    **options) -> CaptureResult:
    """Track key-points marked on the first frame through a clip (the Python API of the capture).

    Args:
        frames: a path (folder, glob, GIF, MP4), images ``(F, C, H, W)`` in [0, 1] (C = 1, 3 or 4), or
            masks ``(F, H, W)`` bool.
        keypoints: ``(K, 2)`` positions on frame 0, or a mapping name -> (x, y).
        keypoint_names: names when ``keypoints`` is an array.
        n_points: contour points per frame.
        foreground: options of :func:`torchretarget.image.foreground.foreground_masks` for images.
        **options: tracking and matching options of :func:`track_contours`.

    Returns:
        :class:`~torchretarget.track.result.CaptureResult` with ``keypoints (F, K, 2)`` and
        ``confidence (F, K)``.

    Convention: pixel coordinates of the frames, x right, y down.

    Example:
        >>> from torchretarget.synthetic.cartoon import synthetic_cartoon
        >>> clip = synthetic_cartoon(n_frames=12, width=128, height=128)
        >>> result = track_keypoints(clip.masks, clip.joints[0])
        >>> tuple(result.keypoints.shape)
        (12, 15, 2)
    """
    from ..contour.extract import outer_contours
    from ..image.foreground import foreground_masks

    frame_names = None
    if isinstance(frames, (str, bytes)) or hasattr(frames, "__fspath__"):
        from ..io.frames import load_frames
        clip = load_frames(frames)
        frames, frame_names = clip.images, clip.names
    frames = as_tensor(frames, "frames")
    if isinstance(keypoints, dict):
        keypoint_names = list(keypoints)
        keypoints = [keypoints[k] for k in keypoint_names]
    if frames.dtype == torch.bool:
        check_shape(frames, "frames", ("F", "H", "W"))
        masks = frames
    else:
        check_shape(frames, "frames", ("F", "C", "H", "W"))
        frames = frames.float()
        if frames.shape[1] not in (1, 3, 4):
            raise InputError(f"frames: expected (F, C, H, W) with C = 1, 3 or 4 channels, got shape "
                             f"{tuple(frames.shape)}" + (" (channels last? permute(0, 3, 1, 2))"
                                                         if frames.shape[-1] in (1, 3, 4) else ""))
        if frames.shape[1] == 1:
            masks = frames[:, 0] > 0.5
        else:
            masks = foreground_masks(frames, names=frame_names, **(foreground or {}))
    if masks.shape[0] < 2:
        raise InputError(f"frames: expected at least 2 frames to track, got {masks.shape[0]}")
    contours = outer_contours(masks, n_points=n_points, names=frame_names)
    return track_contours(contours, masks, as_tensor(keypoints, "keypoints", dtype=contours.dtype),
                          keypoint_names=keypoint_names, frame_names=frame_names, progress=progress, **options)
