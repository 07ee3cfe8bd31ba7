"""Config of ``task: motion_to_drawing``: a BVH motion-capture clip animates a drawn character.

The clip's joints are mapped to the character's (torchretarget.mocap.mapping, with optional
overrides), projected on the drawing's plane as bone directions (torchretarget.mocap.projection),
and the drawing follows them through our ARAP (one factorisation for the whole clip); the
character's mesh, rigidity and rendering settings are the cartoon target's.
"""
from __future__ import annotations

import pathlib
from dataclasses import dataclass
from typing import List, Literal, Optional

from ..core.errors import ConfigError
from .cartoon_target import TargetARAPSection, TargetMeshSection, TargetRenderSection
from .common import RunSection, check_frame_range
from .schema import option

Plane = Literal["frontal", "sagittal", "pca"]


@dataclass
class MotionSection:
    """The BVH clip and which part of it is used."""

    bvh: pathlib.Path = option(doc="the BVH file (HIERARCHY and MOTION)")
    mapping: Optional[pathlib.Path] = option(None, "YAML file of joint mapping overrides: character joint: BVH "
                                                   "joint (or null: follows its parent); the rest is mapped "
                                                   "automatically")
    start: int = option(0, "first BVH frame used", min=0)
    stop: Optional[int] = option(None, "BVH frame after the last one used (null: to the end)", min=1)
    fps: Optional[float] = option(30.0, "frame rate of the animation: the clip is resampled (joint positions "
                                        "interpolated between its frames); null keeps the clip's frames and rate",
                                  min=0, exclusive_min=True)
    up: Literal["auto", "+x", "-x", "+y", "-y", "+z", "-z"] = option(
        "auto", "the BVH's up axis; auto: the world axis nearest to the feet -> root direction of the rest pose")
    facing: Literal["frame", "first_frame"] = option(
        "frame", "the body frame the joints are projected in: each frame's own heading (a performer who turns is "
                 "still seen from the front, as AnimatedDrawings does) or the first frame's")


@dataclass
class ProjectionGroup:
    """Character joints whose bones share a projection plane (a limb group)."""

    name: str = option("group", "name of the group (for the log and metrics.json)")
    joints: List[str] = option([], "character joint names; a bone belongs to the group of the joint it ends at")
    method: Plane = option("pca", "frontal, sagittal, or pca: of the two, the plane that keeps the most of the "
                                  "group's motion over the clip")


@dataclass
class ProjectionSection:
    """How the 3D motion reaches the drawing's plane."""

    method: Plane = option("frontal", "plane of the bones not in a group (and of the root motion, unless the "
                                      "root joint is in a group): frontal (the performer seen from the front), "
                                      "sagittal (from the side, forward to the right), or pca")
    groups: List[ProjectionGroup] = option([], "limb groups with their own plane (AnimatedDrawings' "
                                               "bvh_projection_bodypart_groups)")
    reference: Literal["absolute", "rest", "first_frame"] = option(
        "absolute", "what a drawn bone's direction follows: absolute, its projected BVH segment's direction "
                    "(the mocap's pose, as AnimatedDrawings does); rest, the segment's rotation since the BVH's "
                    "rest pose (the drawing taken to be in that pose: keeps a side-view or quadruped drawing's "
                    "own bone directions); first_frame, its rotation since the clip's first frame (frame 0 is "
                    "the drawing as drawn)")
    foreshortening: bool = option(False, "a bone's drawn length follows its projected length ratio (a limb "
                                         "pointing at the viewer shortens); false: the drawing's lengths")
    min_length: float = option(0.2, "with foreshortening, the shortest drawn bone, a fraction of its rest length "
                                    "(0 lets a bone along the view vanish)", min=0, max=1)
    hold_below: float = option(0.1, "a bone whose projected length is under this fraction of its 3D length "
                                    "points at the viewer and has no direction in the plane: its last one is "
                                    "held", min=0, max=1)
    root_motion: bool = option(True, "the character moves in the plane with the BVH root (scaled by root_scale)")
    root_scale: Optional[float] = option(None, "pixels per BVH unit of the root motion; null: the character's "
                                               "hip height over the BVH's (first frame)", min=0, exclusive_min=True)
    ground: bool = option(True, "no frame puts a joint below the first frame's lowest one (the frame is lifted)")

    def validate(self, where: str) -> None:
        seen = {}
        for i, g in enumerate(self.groups):
            for j in g.joints:
                if j in seen:
                    raise ConfigError(f"{where}.groups[{i}].joints: {j!r} is already in group {seen[j]!r}")
                seen[j] = g.name


@dataclass
class CharacterSection:
    """The drawn character and how it is meshed, deformed and drawn."""

    folder: pathlib.Path = option(doc="an AnimatedDrawings character folder (texture.png, mask.png, "
                                      "char_cfg.yaml with the joints)")
    mesh: TargetMeshSection = option(TargetMeshSection(), "silhouette triangulation")
    arap: TargetARAPSection = option(TargetARAPSection(), "as-rigid-as-possible deformation (rigidity by "
                                                          "character joint name)")
    render: TargetRenderSection = option(TargetRenderSection(), "rendering of the frames")
    canvas: Literal["fit", "drawing"] = option("fit", "the animation's window: fit, the drawing grown to hold "
                                                      "every frame (root motion included); drawing, the "
                                                      "drawing's own (plus render.margin)")
    skeleton_width: int = option(3, "line width in pixels of the projected BVH skeleton in side_by_side.gif",
                                 min=1)
    baseline: bool = option(False, "also deform by the TPS baseline and write its distortion (and baseline.gif)")


@dataclass
class MotionToDrawingConfig:
    """Top level of a ``task: motion_to_drawing`` config."""

    task: Literal["motion_to_drawing"] = option("motion_to_drawing", "which pipeline runs")
    name: str = option("motion_to_drawing", "name of the run (used for default output folder names)")
    motion: MotionSection = option(doc="the BVH clip")
    character: CharacterSection = option(doc="the drawn character")
    projection: ProjectionSection = option(ProjectionSection(), "projection to the drawing's plane")
    run: RunSection = option(RunSection(), "execution settings")

    def validate(self, where: str) -> None:
        check_frame_range("motion", self.motion.start, self.motion.stop)
