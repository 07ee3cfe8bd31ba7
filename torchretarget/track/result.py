"""What key-point capture returns."""
from __future__ import annotations

from typing import List, NamedTuple

import torch


class CaptureResult(NamedTuple):
    """Key-points tracked through a clip.

    Convention: pixel coordinates of the source frames, x right, y down.

    Attributes:
        keypoints: ``(F, K, 2)`` tracked key-point positions.
        confidence: ``(F, K)`` in [0, 1]; 1 at frame 0 (given by the user).
        keypoint_names: the K names, in order.
        frames: F frame names (source file names or ``frame_0000``-style indices).
        contours: ``(F, N, 2)`` outer contours, counter-clockwise as seen on screen.
        masks: ``(F, H, W)`` bool foreground masks.
        matches: ``(F-1, N)`` int64: contour point ``i`` of frame f matched to point ``matches[f, i]`` of
            frame f+1, or -1 where it matched a dummy (outlier).
        match_cost: ``(F-1,)`` mean shape-context cost of each consecutive match.
        failed: indices of frames whose tracking was unreliable (warned about).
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
