"""Config of ``task: cartoon``: capture key-points from a clip (and, with ``target``, retarget them)."""
from __future__ import annotations

import pathlib
from dataclasses import dataclass
from typing import Dict, Literal, Optional, Tuple

from ..core.errors import ConfigError
from .cartoon_target import TargetSection
from .common import RunSection
from .schema import option


@dataclass
class SyntheticSource:
    """A generated articulated cartoon (used when ``source.frames`` is not given)."""

    n_frames: int = option(48, "frames to generate", min=2)
    width: int = option(256, "frame width in pixels", min=32)
    height: int = option(256, "frame height in pixels", min=32)
    motion: Literal["walk", "wave", "jump"] = option("walk", "which motion the character performs")
    seed: int = option(0, "seed of the character's proportions and motion phase", min=0)


@dataclass
class SourceSection:
    """The clip to capture and the key-points marked on its first frame."""

    frames: Optional[pathlib.Path] = option(None, "folder or glob of PNG/JPEG frames, an animated GIF or an MP4; "
                                                  "null generates the synthetic cartoon")
    synthetic: SyntheticSource = option(SyntheticSource(), "the generated clip used when frames is null")
    keypoints: Dict[str, Tuple[float, float]] = option({}, "name: [x, y] on frame 0, pixels, x right, y down; "
                                                             "empty uses the synthetic character's joints")
    skeleton: Dict[str, Optional[str]] = option({}, "key-point name: parent name (null for the root), the source's "
                                                    "bones: tracking keeps each at its frame-0 length within "
                                                    "capture.tracking.bone_tolerance; empty: no bone prior")
    fps: Optional[float] = option(None, "frame rate of the clip; null reads it from the file (12 for image folders)",
                                  min=0, exclusive_min=True)
    start: int = option(0, "first frame used", min=0)
    stop: Optional[int] = option(None, "frame after the last one used (null: to the end)", min=1)
    step: int = option(1, "use every step-th frame", min=1)


@dataclass
class ForegroundSection:
    """How the character is separated from the background."""

    method: Literal["auto", "alpha", "median", "background", "color_key"] = option(
        "auto", "alpha channel, the clip's median background, a given background image, or a colour key; "
                "auto: alpha when transparent, else the border colour on a plain background, else the median")
    background: Optional[pathlib.Path] = option(None, "background image for method 'background'")
    color_key: Optional[Tuple[float, float, float]] = option(None, "RGB in [0, 1] of the backdrop for 'color_key'")
    threshold: Optional[float] = option(None, "colour distance (0..1) above which a pixel is foreground (not used "
                                              "by 'alpha'); null: automatic, half of Otsu's threshold of the clip's "
                                              "distances, between 0.04 and 0.1",
                                        min=0, max=1)
    alpha_threshold: float = option(0.5, "alpha above which a pixel is foreground for 'alpha' (half coverage)",
                                    min=0, max=1)
    blur_sigma: float = option(1.0, "Gaussian blur (pixels) before thresholding; 0 disables", min=0)
    open_radius: int = option(1, "morphological opening radius (removes specks)", min=0)
    close_radius: int = option(2, "morphological closing radius (bridges small gaps)", min=0)
    fill_holes: bool = option(True, "fill holes inside the silhouette")
    blob_ambiguity: float = option(0.9, "refuse a frame whose second-largest blob is at least this fraction of the "
                                        "largest", min=0, max=1)


@dataclass
class ContourSection:
    n_points: int = option(150, "points sampled uniformly by arc length on each outer contour", min=8)
    smooth_sigma: float = option(1.0, "Gaussian smoothing of the traced contour (in contour vertices) before "
                                      "resampling; removes the pixel staircase", min=0)


@dataclass
class ShapeContextSection:
    n_radial: int = option(5, "radial (log-distance) bins; the paper used 8, Belongie et al. 5", min=1)
    n_angular: int = option(12, "angular bins; the paper used 4, Belongie et al. 12", min=1)
    r_inner: float = option(0.125, "inner radius of the log-polar grid, in units of the mean pairwise distance",
                            min=0, exclusive_min=True)
    r_outer: float = option(2.0, "outer radius of the log-polar grid, in units of the mean pairwise distance",
                            min=0, exclusive_min=True)
    rotation_invariant: bool = option(False, "measure angles relative to each point's tangent")

    def validate(self, where: str) -> None:
        if self.r_outer <= self.r_inner:
            raise ConfigError(f"{where}.r_outer: expected a value > r_inner ({self.r_inner}), got {self.r_outer}")


@dataclass
class MatchingSection:
    method: Literal["hungarian", "sinkhorn"] = option("hungarian", "exact assignment or differentiable Sinkhorn")
    outlier_cost: float = option(0.25, "cost of matching a point to a dummy (outlier); chi-square costs lie in [0, 1]",
                                 min=0, exclusive_min=True)
    sinkhorn_epsilon: float = option(0.02, "entropic regularisation of Sinkhorn", min=0, exclusive_min=True)
    sinkhorn_iterations: int = option(100, "Sinkhorn iterations", min=1)
    locality: float = option(0.1, "weight of the normalised point distance added to the descriptor cost (keeps "
                                  "matches local between consecutive frames); 0 uses descriptors alone", min=0)
    backend: Literal["auto", "torch", "numba"] = option(
        "auto", "the matching's implementation: numba (compiled CPU kernels, Hungarian only), torch (torch ops), "
                "or auto: numba where it applies and is installed, else torch (the same matches)")


@dataclass
class TPSSection:
    iterations: int = option(3, "match, warp, re-match rounds (Belongie et al.)", min=1)
    regularization: Tuple[float, ...] = option([1.0, 1.0, 1.0], "TPS bending regulariser per round, in units of the "
                                                                "mean squared point distance; constant: annealing "
                                                                "it lets the frame-to-frame chain overfit and drift",
                                               min=0)


@dataclass
class TrackingSection:
    anchor: Literal["none", "first", "keyframes"] = option(
        "first", "drift guard: also match each frame against frame 0 ('first') or against the nearest earlier frame "
                 "that tracked well ('keyframes'), and fuse with the frame-to-frame chain")
    anchor_weight: float = option(0.5, "weight of the anchored estimate in the fusion (0 = chain only)", min=0, max=1)
    keep_inside: bool = option(True, "project key-points that leave the silhouette back onto it")
    bone_tolerance: float = option(0.0, "with source.skeleton: the fraction by which a bone may stretch or shrink "
                                        "before tracking corrects it (0: rigid bones; raise it for cartoon squash and "
                                        "stretch or limbs that foreshorten)", min=0, max=0.95)
    min_confidence: float = option(0.3, "warn for frames whose key-point confidence falls below this", min=0, max=1)


@dataclass
class CaptureSection:
    foreground: ForegroundSection = option(ForegroundSection(), "background subtraction")
    contour: ContourSection = option(ContourSection(), "contour sampling")
    shape_context: ShapeContextSection = option(ShapeContextSection(), "log-polar descriptors")
    matching: MatchingSection = option(MatchingSection(), "point correspondence")
    tps: TPSSection = option(TPSSection(), "thin-plate spline fitting")
    tracking: TrackingSection = option(TrackingSection(), "key-point tracking")


@dataclass
class CartoonOutputSection:
    masks: bool = option(True, "write the foreground masks as PNGs in masks/")
    overlay: bool = option(True, "write overlay.gif: contour, matches and tracked key-points")
    overlay_fps: Optional[float] = option(None, "frame rate of the written animations (null: the clip's)",
                                          min=0, exclusive_min=True)


@dataclass
class CartoonConfig:
    """Top level of a ``task: cartoon`` config."""

    task: Literal["cartoon"] = option("cartoon", "which pipeline runs")
    name: str = option("cartoon", "name of the run (used for default output folder names)")
    source: SourceSection = option(SourceSection(), "the clip and its first-frame key-points")
    capture: CaptureSection = option(CaptureSection(), "contour tracking settings")
    target: Optional[TargetSection] = option(None, "the character that performs the captured motion; omit (null) "
                                                   "to capture only, {} for the synthetic target character")
    output: CartoonOutputSection = option(CartoonOutputSection(), "what is written besides capture.json")
    run: RunSection = option(RunSection(), "execution settings")
