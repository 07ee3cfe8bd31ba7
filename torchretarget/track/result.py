"""What key-point capture returns."""
from __future__ import annotations

from typing import List, NamedTuple, Optional

import torch


class CaptureResult(NamedTuple):
    """Key-points tracked through a clip.

    Convention: pixel coordinates of the source frames, x right, y down.

    Attributes:
        keypoints: ``(F, K, 2)`` tracked key-point positions.
        confidence: ``(F, K)`` in [0, 1]; 1 at frame 0 (given by the user). ``exp(-expected_error / 2.49)``
            (times a penalty for key-points pulled back onto the silhouette): 0.3, the default warning
            threshold, is an expected error of 3 % of the diagonal.
        keypoint_names: the K names, in order.
        frames: F frame names (source file names or ``frame_0000``-style indices).
        contours: ``(F, N, 2)`` outer contours, counter-clockwise as seen on screen.
        masks: ``(F, H, W)`` bool foreground masks.
        matches: ``(F-1, N)`` int64: contour point ``i`` of frame f matched to point ``matches[f, i]`` of
            frame f+1, or -1 where it matched a dummy (outlier).
        match_cost: ``(F-1,)`` mean shape-context cost of each consecutive match.
        failed: indices of frames whose tracking was unreliable (warned about).
        sigma: ``(F, K)`` pixels, the standard deviation the tracker carries for each key-point (0 at frame 0).
        spread: ``(F, K)`` pixels, the distance between the chained and the anchored estimates (``sigma``
            where there was no anchored estimate).
        expected_error: ``(F, K)`` the error to expect, in % of the frame's bounding-box diagonal: a
            monotone map of ``sigma`` and ``spread`` fitted on the drawn-clip harness
            (``scripts/eval_capture.py --calibrate``; docs/matching.md).
        anchor_share: ``(F, K)`` the weight the fused estimate gave the anchored one (0 where it was rejected
            or there was none; 0 at frame 0).
    """

    keypoints: torch.Tensor
    confidence: torch.Tensor
    keypoint_names: List[str]
    frames: List[str]
    contours: torch.Tensor
    masks: torch.Tensor
    matches: torch.Tensor
    match_cost: torch.Tensor
    failed: List[int]
    sigma: Optional[torch.Tensor] = None
    spread: Optional[torch.Tensor] = None
    expected_error: Optional[torch.Tensor] = None
    anchor_share: Optional[torch.Tensor] = None
