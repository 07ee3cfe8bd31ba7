"""Config of ``task: deformation_transfer``: source OBJ poses onto a target OBJ mesh (thesis eq. 3.3)."""
from __future__ import annotations

import pathlib
from dataclasses import dataclass
from typing import List, Literal, Optional, Tuple, Union

from ..core.errors import ConfigError
from .common import RunSection, check_frame_range
from .schema import option


@dataclass
class DTSourceSection:
    """The source character: its rest pose and the animation to transfer."""

    reference: pathlib.Path = option(doc="rest-pose mesh (OBJ, PLY or OFF) the poses deform")
    poses: Union[pathlib.Path, List[pathlib.Path]] = option(
        doc="the animation: a folder, a glob pattern (natural sort) or a list of mesh files, all with the "
            "reference's vertex order")
    start: int = option(0, "first pose used", min=0)
    stop: Optional[int] = option(None, "pose after the last one used (null: to the end)", min=1)
    step: int = option(1, "use every step-th pose", min=1)
    sequence: bool = option(False, "the poses are frames of one animation (temporal terms on by default); false: "
                                   "separate poses, each transferred on its own (weights.w5 null means 0)")


@dataclass
class DTTargetSection:
    """The target character."""

    reference: pathlib.Path = option(doc="the target's rest-pose mesh (OBJ, PLY or OFF)")
    first_frame: Optional[pathlib.Path] = option(None, "a target pose that frame 0 is pulled towards by E5 (the "
                                                       "thesis's first-frame keyframe); null solves frame 0 without E5")


@dataclass
class DTMarkersSection:
    """Marker pairs (source vertex, target vertex), 0-based: a file or an inline list."""

    file: Optional[pathlib.Path] = option(None, "Sumner's .cons file or a YAML file with a 'markers' list of "
                                                "'source:target' entries")
    pairs: List[Tuple[int, int]] = option([], "inline [source, target] pairs (used when file is null)")

    def validate(self, where: str) -> None:
        if self.file is None and not self.pairs:
            raise ConfigError(f"{where}: expected markers.file or markers.pairs, got neither")
        if self.file is not None and self.pairs:
            raise ConfigError(f"{where}: expected markers.file or markers.pairs, got both")


@dataclass
class DTWeightsSection:
    """Weights of equation (3.3); the thesis's values (w1 = w2 = w4 = 1, w3 = 2, w5 = w1)."""

    w1: float = option(1.0, "E1: corresponding triangles follow the source's deformation gradients",
                       min=0, exclusive_min=True)
    w2: float = option(1.0, "E2: orphan triangles follow the triangles around them", min=0)
    w3: float = option(2.0, "E3: close vertex pairs across components keep their offsets (Zhou et al. 2010)", min=0)
    w4: float = option(1.0, "E4: Laplacian detail on components without correspondence", min=0)
    w5: Optional[float] = option(None, "E5: each triangle's transform close to its neighbouring frames' (temporal "
                                       "coherence); null: 1 for an animation (rig_retarget, or source.sequence: "
                                       "true), 0 for a set of separate poses", min=0)
    two_sided: bool = option(True, "E5 towards both neighbouring frames (forward and backward passes averaged: "
                                   "smoothing without lag); false: towards the previous frame only (the thesis)")


@dataclass
class DTCorrespondenceSection:
    """Sumner and Popovic's correspondence: the source reference deformed onto the target."""

    smoothness_weight: float = option(1.0, "ws: adjacent source triangles deform alike", min=0, exclusive_min=True)
    identity_weight: float = option(0.001, "wi: source triangles keep their shape", min=0)
    closest_weights: List[float] = option([1.0, 10.0, 100.0, 1000.0, 5000.0],
                                          "wc per round (raised over the rounds; a markers-only round runs first)",
                                          min=0, exclusive_min=True)
    max_distance: float = option(0.1, "farthest closest point accepted, fraction of the target's bounding-box "
                                      "diagonal", min=0, exclusive_min=True)
    centroid_threshold: float = option(0.05, "farthest centroid distance of paired triangles, same units",
                                       min=0, exclusive_min=True)


@dataclass
class DTSolveSection:
    """How the meshes are connected for the solves."""

    weld_tolerance: float = option(1e-6, "weld vertices (of both meshes) closer than this fraction of the "
                                         "bounding-box diagonal for the solves (seams move together); 0 disables",
                                   min=0)
    proximity: float = option(0.01, "E3 pairs join vertices of different components closer than this fraction "
                                    "of the diagonal", min=0)


@dataclass
class DTOutputSection:
    poses: bool = option(True, "write the target's poses as OBJ files in poses/")
    gif: bool = option(True, "write side_by_side.gif: the source beside the target, shaded")
    gif_size: int = option(256, "height and width of each half of the GIF, pixels", min=16)
    view: Literal["front", "side", "back", "top"] = option("side", "camera of the GIF (side: from +x)")
    fps: float = option(8.0, "frame rate of the GIF", min=0, exclusive_min=True)


@dataclass
class DeformationTransferConfig:
    """Top level of a ``task: deformation_transfer`` config."""

    task: Literal["deformation_transfer"] = option("deformation_transfer", "which pipeline runs")
    name: str = option("deformation_transfer", "name of the run (used for default output folder names)")
    source: DTSourceSection = option(doc="the source rest pose and animation")
    target: DTTargetSection = option(doc="the target mesh")
    markers: DTMarkersSection = option(doc="marker pairs between source and target")
    weights: DTWeightsSection = option(DTWeightsSection(), "energy weights w1..w5")
    correspondence: DTCorrespondenceSection = option(DTCorrespondenceSection(), "correspondence settings")
    solve: DTSolveSection = option(DTSolveSection(), "mesh connectivity for the solves")
    output: DTOutputSection = option(DTOutputSection(), "what is written besides transfer.npz and metrics.json")
    run: RunSection = option(RunSection(), "execution settings")

    def validate(self, where: str) -> None:
        check_frame_range("source", self.source.start, self.source.stop)
