"""Config of the retargeting half of ``task: cartoon``: the ``target`` section.

With a ``target`` section, a cartoon run captures the clip's key-points and then drives a new
character with them (Igarashi et al.'s as-rigid-as-possible manipulation of its triangulated
silhouette). ``image: null`` uses the generated synthetic target character.
"""
from __future__ import annotations

import pathlib
from dataclasses import dataclass
from typing import Dict, List, Literal, Optional, Tuple

from ..core.errors import ConfigError
from .schema import option


@dataclass
class TargetMeshSection:
    """How the target's silhouette is triangulated."""

    tolerance: float = option(1.0, "outline simplification (Douglas-Peucker) tolerance, pixels; 0 keeps the pixel "
                                   "outline", min=0)
    max_edge: Optional[float] = option(None, "target edge length, pixels; null picks it from the silhouette's area "
                                             "(about 1.5k interior vertices)", min=0, exclusive_min=True)
    min_angle: float = option(25.0, "smallest triangle angle wanted, degrees (sharp outline corners excepted)",
                              min=5, max=34)
    holes: bool = option(True, "respect holes in the silhouette (else fill them)")


@dataclass
class RigidRegion:
    """A polygon of the target image whose triangles get their own rigidity."""

    polygon: List[Tuple[float, float]] = option([], "vertices [x, y] of the polygon, target image pixels (>= 3)")
    weight: float = option(10.0, "rigidity of the triangles whose centroid is inside (1 = default)",
                           min=0, exclusive_min=True)

    def validate(self, where: str) -> None:
        if len(self.polygon) < 3:
            raise ConfigError(f"{where}.polygon: expected at least 3 points [x, y], got {len(self.polygon)}")


@dataclass
class TargetARAPSection:
    """As-rigid-as-possible deformation settings."""

    rigidity: Dict[str, float] = option({}, "key-point name: weight; triangles closer to that key-point than to any "
                                            "other get this rigidity (e.g. {torso: 10} for a stiff torso); 1 = "
                                            "default", min=0, exclusive_min=True)
    regions: List[RigidRegion] = option([], "polygons with their own rigidity (applied after 'rigidity')")
    iterations: int = option(10, "local/global refinement iterations (Sorkine and Alexa) after Igarashi's two-step "
                                 "closed form, on its factored system; 0 keeps the closed form", min=0)
    acceleration: Literal["anderson", "none"] = option(
        "anderson", "speed-up of the refinement: safeguarded Anderson acceleration (the energy still never rises) "
                    "or none (plain local/global steps)")
    energy: Literal["area", "edges"] = option(
        "area", "what the refinement minimises: area, the rest-area-weighted |J - R|^2 that metrics.json measures "
                "(cotangent edge weights, a second factorisation); edges, step two's uniform edge energy on its "
                "own factorisation")
    flip_rounds: int = option(12, "flip guard: on a frame with inverted triangles, rounds of stiffening them and "
                                  "their neighbours (x2 rigidity per round) and re-solving the patch around them "
                                  "(the rest of the frame held), then flip-free descent; 0 only reports them",
                              min=0)


@dataclass
class TargetMotionSection:
    """How the source key-points' motion becomes the target's handle paths."""

    mapping: Literal["auto", "skeleton", "displacement"] = option(
        "auto", "skeleton: every target bone turns as its source bone and keeps its own length, the roots follow "
                "the scaled displacement; displacement: every handle follows its source key-point's scaled "
                "displacement; auto: skeleton when the target has one (target.skeleton or a character folder)")
    stretch: Optional[Tuple[float, float]] = option(
        None, "squash and stretch for the skeleton mapping: [lo, hi], a bone's length follows its source bone's "
              "length ratio to frame 0 clamped to this range (null: lengths kept)", min=0)

    def validate(self, where: str) -> None:
        if self.stretch is not None and not (0 < self.stretch[0] <= 1 <= self.stretch[1]):
            raise ConfigError(f"{where}.stretch: expected [lo, hi] with 0 < lo <= 1 <= hi, got {list(self.stretch)}")


@dataclass
class TargetRenderSection:
    """How the deformed character is drawn."""

    background: Tuple[float, float, float] = option((1.0, 1.0, 1.0), "RGB in [0, 1] behind the character",
                                                    min=0, max=1)
    background_image: Optional[pathlib.Path] = option(None, "image drawn behind the character instead (resized to "
                                                            "the canvas)")
    supersample: int = option(2, "anti-aliasing: sub-pixels per pixel along each axis (1 = off)", min=1, max=8)
    margin: int = option(0, "pixels added around the target image on every side of the canvas", min=0)
    png_frames: bool = option(True, "write every frame as PNG in frames/")
    mp4: bool = option(True, "write animation.mp4 (H.264)")
    side_by_side: bool = option(True, "write side_by_side.gif: source | target")
    debug_overlay: bool = option(True, "write debug_overlay.gif: the mesh and the handles over the frames")
    layers: Literal["skeleton", "index"] = option(
        "skeleton", "drawing order where parts overlap (a limb across the body): skeleton: each triangle takes the "
                    "depth of its nearest bone, its number of bones from the root (extremities in front), when "
                    "the target has a skeleton; index: the triangles' order")
    depth: Dict[str, float] = option({}, "key-point name: depth of the triangles of the bone ending there (larger is "
                                         "in front), overriding the skeleton's order")
    spritesheet: bool = option(True, "write spritesheet.png (the frames in a grid) and spritesheet.json (frame table)")
    spritesheet_columns: Optional[int] = option(None, "frames per row of the sprite sheet (null: about square)",
                                                min=1)


@dataclass
class TargetSection:
    """The character that performs the captured motion (omit the section to capture only)."""

    image: Optional[pathlib.Path] = option(None, "the target character's picture (RGBA, or RGB with a mask or a "
                                                 "plain background); null uses the synthetic target character")
    mask: Optional[pathlib.Path] = option(None, "8-bit mask image (white = character), for silhouette 'mask'")
    character: Optional[pathlib.Path] = option(None, "an AnimatedDrawings character folder (texture.png, mask.png, "
                                                     "char_cfg.yaml): its picture and mask (unless image / mask "
                                                     "are given) and its joints as key-points, those named like "
                                                     "the source's (keypoints entries override them)")
    silhouette: Literal["auto", "alpha", "mask", "background"] = option(
        "auto", "how the character is separated: its alpha channel, the mask file, or a plain background colour "
                "(estimated from the image border); auto picks mask if given, else alpha if the image has "
                "transparency, else background")
    threshold: float = option(0.5, "alpha or mask cut-off; for 'background' the colour distance (0..1) above which "
                                   "a pixel is the character", min=0, max=1)
    keypoints: Dict[str, Tuple[float, float]] = option({}, "name: [x, y] on the target image, pixels, the same names "
                                                             "as source.keypoints; empty uses the synthetic "
                                                             "character's joints")
    pose: Dict[str, Tuple[float, float]] = option({}, "first-frame pose: name: [x, y] where a handle is moved to at "
                                                        "frame 0 (the others stay at rest); the motion is applied "
                                                        "from there")
    motion_scale: Optional[float] = option(None, "source-to-target scale of the motion; null: the ratio of the "
                                                 "key-point sets' bounding-box diagonals (target / source frame 0)",
                                           min=0, exclusive_min=True)
    skeleton: Dict[str, Optional[str]] = option({}, "key-point name: parent name (null for the root), the target's "
                                                     "bones for motion.mapping skeleton; empty: the character "
                                                     "folder's char_cfg.yaml parents, if any")
    motion: TargetMotionSection = option(TargetMotionSection(), "motion mapping")
    builtin: Literal["synthetic", "skimage_horse"] = option(
        "synthetic", "the built-in target used when image is null: the generated synthetic character, or "
                     "scikit-image's horse silhouette (skimage.data.horse(), painted; give its keypoints)")
    synthetic_seed: int = option(0, "seed of the synthetic target character (image: null)", min=0)
    mesh: TargetMeshSection = option(TargetMeshSection(), "silhouette triangulation")
    arap: TargetARAPSection = option(TargetARAPSection(), "as-rigid-as-possible deformation")
    render: TargetRenderSection = option(TargetRenderSection(), "rendering of the frames")
    baseline: bool = option(True, "also deform by Wang and Li's TPS baseline and write its distortion to "
                                  "metrics.json (and baseline.gif)")

    def validate(self, where: str) -> None:
        for name, w in self.arap.rigidity.items():
            if not w > 0:
                raise ConfigError(f"{where}.arap.rigidity.{name}: expected a value > 0, got {w!r}")
        if self.silhouette == "mask" and self.mask is None:
            raise ConfigError(f"{where}.mask: required when silhouette is 'mask', got null")
        if (self.image is not None or self.builtin == "skimage_horse") and self.character is None and not self.keypoints:
            raise ConfigError(f"{where}.keypoints: required with an image (name: [x, y] for every source "
                              "key-point), got none")
        unknown = set(self.pose) - set(self.keypoints) if self.keypoints else set()
        if unknown:
            raise ConfigError(f"{where}.pose: names {sorted(unknown)} are not in {where}.keypoints "
                              f"({sorted(self.keypoints)})")
        unknown = set(self.arap.rigidity) - set(self.keypoints) if self.keypoints else set()
        if unknown:
            raise ConfigError(f"{where}.arap.rigidity: names {sorted(unknown)} are not in {where}.keypoints "
                              f"({sorted(self.keypoints)})")
