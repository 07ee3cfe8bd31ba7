"""Config of ``task: rig_retarget``: a source animation onto a target rig, as the target's rig parameters
(thesis chapter 3, figure 3.2: motion transfer, then rig parameter recovery).

The transfer sections (``weights``, ``correspondence``, ``solve``) are those of ``task:
deformation_transfer`` and the ``recovery`` section that of ``task: rig_recovery``, so one key means
the same thing in every task.
"""
from __future__ import annotations

import dataclasses
import pathlib
from dataclasses import dataclass
from typing import Dict, List, Literal, Optional, Union

from ..core.errors import ConfigError
from .common import RunSection, check_frame_range
from .deformation_transfer import DTCorrespondenceSection, DTMarkersSection, DTSolveSection, DTWeightsSection
from .rig_recovery import RecoverySection
from .schema import option


@dataclass
class RRSourceSection:
    """The source character and the animation it performs."""

    path: Optional[pathlib.Path] = option(None, "rigged glTF/GLB whose animation is retargeted (evaluated exactly, "
                                                "every channel); null: an OBJ sequence (meshes)")
    animation: Optional[str] = option(None, "animation name of the glTF; null: the first")
    controllers: Optional[pathlib.Path] = option(None, "controllers YAML of the source's rig (the parameters the "
                                                       "chooser reads the source's motion from); null: the default "
                                                       "rig")
    meshes: Optional[Union[pathlib.Path, List[pathlib.Path]]] = option(
        None, "source animation as a mesh sequence (OBJ/PLY/OFF: a folder, a glob or a list, one topology), "
              "used when path is null")
    reference: Optional[pathlib.Path] = option(None, "rest mesh of the mesh sequence (the pose the markers are "
                                                     "placed on); null: the sequence's first mesh")
    fps: float = option(30.0, "sampling rate of the glTF animation, frame rate of a mesh sequence",
                        min=0, exclusive_min=True)
    start: int = option(0, "first frame used", min=0)
    stop: Optional[int] = option(None, "frame after the last one used (null: to the end)", min=1)
    step: int = option(1, "use every step-th frame (the output's frame rate is fps / step)", min=1)


@dataclass
class RRTargetSection:
    """The target character: a rigged model and its controllers."""

    path: pathlib.Path = option(doc="rigged (skinned) glTF/GLB model whose parameters are recovered")
    controllers: Optional[pathlib.Path] = option(None, "controllers YAML on top of the model's skeleton; null: the "
                                                       "default rig (FK for every joint, root translation, morphs)")


@dataclass
class RRMarkersSection(DTMarkersSection):
    """Marker pairs (source vertex, target vertex), 0-based, in the rigs' vertex order; with neither a
    file nor pairs, derived from the joints the two skeletons share."""

    directions: bool = option(True, "with neither file nor pairs (two glTF rigs), the markers come from the joints "
                                    "both skeletons name alike: per shared joint, the vertex nearest to it and "
                                    "(true) the vertices in the six axis directions from it; false: nearest only")

    def validate(self, where: str) -> None:
        if self.file is not None and self.pairs:
            raise ConfigError(f"{where}: expected markers.file or markers.pairs, got both")


@dataclass
class RRFirstFrameSection:
    """The target's first-frame parameters (the thesis's user-given first frame)."""

    values: Dict[str, float] = option({}, "parameter name -> value on top of the rig's defaults (rest pose); "
                                          "unknown names are refused")
    solve: bool = option(False, "recover frame 0 from the transfer of the source's frame 0 (starting from the "
                                "values above), instead of using the values as given")


@dataclass
class RRRecoverySection(RecoverySection):
    """Rig parameter recovery (eq. 3.5), with what makes its curves usable by an animator."""

    parameters: Literal["auto", "all"] = option(
        "auto", "which parameters are solved when recovery.solve is empty: auto (the chooser pulls those the source "
                "animation does not move towards their first-frame values, see recovery.hold; a mesh-sequence "
                "source solves all) or all (every parameter; the prior settles the null spaces)")
    hold: Optional[float] = option(0.1, "with parameters: auto, the weight pulling the parameters the source does "
                                         "not move towards their first-frame values: a soft hold (they move only "
                                         "where the desired meshes need them, e.g. for a channel the rig lacks); "
                                         "null: held exactly", min=0)
    prior: float = option(0.01, "weight of a pull towards recovery.prior_to (squared scale units, against Em in "
                                "squared percent of the diagonal): settles what the meshes leave free",
                          min=0)
    hold_redundant: bool = option(True, "when recovery.solve is empty, hold the parameters of joints that skin no "
                                        "vertex and whose children have all six channels of their own (the root "
                                        "above the feet and the body): other parameters redo any pose of them, an "
                                        "exact null space the curves would wander in")
    prior_to: Literal["source", "first", "motion"] = option(
        "motion", "where the prior pulls: motion (per frame, the first frame's rotations turned by the source's "
                  "motion since its frame 0: the offset frame 0 was solved with kept; with parameters: auto the "
                  "rotations the source moves are pulled with recovery.motion_weight; on RobotExpressive -> Casual "
                  "Female the smallest spans at the same fidelity), first (the first frame's parameters) or source "
                  "(per frame, the source's rotations of the joints both rigs name alike, in the target joint's "
                  "axes; other parameters: the first frame's values); see docs/rig_retarget.md")
    motion_weight: float = option(0.03, "with prior_to: motion and parameters: auto, the prior's weight on the "
                                        "rotations the source moves (squared radians, as recovery.prior)", min=0)
    slow_below: float = option(0.1, "with prior_to: motion and parameters: auto, rotations the source moves by less "
                                    "than this (radians over the clip) are pulled towards its motion with "
                                    "recovery.hold instead of motion_weight: nearly still, held as firmly as the "
                                    "still ones (0: off)", min=0)
    periodic: Optional[bool] = option(None, "the clip loops: the last frame is pulled towards the first frame's "
                                            "parameters so that the recovered loop closes; null: when the source's "
                                            "last pose is its first (within 1 % of the diagonal)")
    periodic_weight: float = option(1.0, "weight of that pull (an Es-like term, in the units of ws)", min=0)
    reweight: int = option(0, "rounds of reweighted least squares after the recovery: each weighs up the vertices "
                              "further than recovery.reweight_above from the desired mesh and solves the clip again, "
                              "so the fit spends less of the worst vertex on the mean (0: the thesis's "
                              "least-squares Em); see docs/rig_retarget.md", min=0)
    reweight_above: float = option(0.015, "that distance, as a fraction of the target's bounding-box diagonal",
                                   min=0, exclusive_min=True)
    reweight_hold: bool = option(True, "with parameters: auto, the reweighted rounds hold what the chooser holds "
                                       "(the parameters the source does not move and, with prior_to: motion, the "
                                       "rotations it moves by less than recovery.slow_below; nothing with hold: "
                                       "null) exactly at the first solve's values, so only what the source "
                                       "moves chases the worst vertices (false: all free)")
    unwrap: bool = option(True, "make the recovered rotation curves continuous: each joint's rotation vector takes "
                                "the equivalent (the same rotation, whole turns apart) closest to the previous "
                                "frame's, frame 0 the one closest to the source's frame 0 (the meshes do not "
                                "change; spans and loop closure measure real motion)")


# the Python API's name of the section: retarget_rig(..., recovery=RetargetRecoveryOptions(...))
RetargetRecoveryOptions = RRRecoverySection


@dataclass
class TransferOptions:
    """The motion transfer's options of :func:`~torchretarget.pipelines.rig_retarget.retarget_rig`: the config's
    ``weights``, ``correspondence`` and ``solve`` sections, as they are (``TransferOptions(cfg.weights,
    cfg.correspondence, cfg.solve)``), so the config and the API share one definition of every default."""

    weights: DTWeightsSection = dataclasses.field(default_factory=DTWeightsSection)
    correspondence: DTCorrespondenceSection = dataclasses.field(default_factory=DTCorrespondenceSection)
    solve: DTSolveSection = dataclasses.field(default_factory=DTSolveSection)

    @classmethod
    def from_config(cls, cfg) -> "TransferOptions":
        """The options of a ``task: rig_retarget`` (or ``deformation_transfer``) config."""
        return cls(cfg.weights, cfg.correspondence, cfg.solve)


@dataclass
class RRDesiredSection:
    """How the desired target meshes (what the recovery fits) are made from the source."""

    skin_blend: bool = option(True, "two rigs (a glTF source): each target triangle gets the source's joint "
                                    "rotations blended by the target's skin weights, so the meshes do not stretch "
                                    "across joints (the per-triangle transfer hands neighbouring triangles two "
                                    "segments' rotations there); each piece is placed where the transfer put it. "
                                    "false: the deformation transfer's meshes as they are")
    skin_pull_joints: Dict[str, float] = option({}, "with skin_blend: joint name or glob -> the weight of the blend's "
                                                    "rotation in the ARAP rounds of the triangles skinned to it "
                                                    "(blended by the skin weights; elsewhere 0.2): higher keeps the "
                                                    "skin's own shape there, which the rig reaches, lower stretches "
                                                    "less; see docs/rig_retarget.md")
    skin_pull_stretch: Optional[float] = option(None, "with skin_pull_joints: the pulls above 0.2 scaled up "
                                                      "(x1, 1.5, 2, 2.5, 3) per clip as far as the desired meshes' "
                                                      "edge-stretch p95 stays within this multiple of the "
                                                      "source's (e.g. 1.45); the scale chosen is in metrics.json "
                                                      "(transfer.skin_pull). null: the pulls as given",
                                                min=0.0, exclusive_min=True)
    skin_pull_scaled: List[str] = option([], "with skin_pull_stretch: the keys of skin_pull_joints whose pulls are "
                                             "scaled (e.g. the chest's; Dance's upper arms fit worse with the "
                                             "forearms' scaled); empty: every pull above 0.2")


@dataclass
class RROutputSection:
    """What is written besides rig_params.json, transfer.npz and metrics.json."""

    glb: bool = option(True, "write retargeted.glb: the target model with the recovered animation")
    animation_name: str = option("retargeted", "name of the animation added to retargeted.glb")
    curves: bool = option(True, "write param_curves.png")
    max_curves: int = option(36, "plot at most this many parameters (those that move most)", min=1)
    gif: bool = option(True, "write side_by_side.gif: the source beside the recovered target, shaded")
    gif_size: int = option(256, "height and width of each panel of the GIF, pixels", min=16)
    view: Literal["front", "side", "back", "top"] = option("front", "camera of the GIF's first row (front: from +z)")
    second_view: Optional[Literal["front", "side", "back", "top", "three_quarter"]] = option(
        "side", "camera of a second row of the GIF (side: from +x, where a walk's feet can be judged; "
                "three_quarter: 45 degrees between front and side); null: one row")
    gif_fps: Optional[float] = option(None, "frame rate of the GIF (null: the output's)", min=0, exclusive_min=True)


@dataclass
class RigRetargetConfig:
    """Top level of a ``task: rig_retarget`` config."""

    task: Literal["rig_retarget"] = option("rig_retarget", "which pipeline runs")
    name: str = option("rig_retarget", "name of the run (used for default output folder names)")
    source: RRSourceSection = option(RRSourceSection(), "the source animation")
    target: RRTargetSection = option(doc="the target rigged model")
    markers: RRMarkersSection = option(RRMarkersSection(), "marker pairs; empty: from the shared joint names")
    first_frame: RRFirstFrameSection = option(RRFirstFrameSection(), "the target's first-frame parameters")
    weights: DTWeightsSection = option(DTWeightsSection(), "deformation transfer weights w1..w5 (eq. 3.3)")
    correspondence: DTCorrespondenceSection = option(DTCorrespondenceSection(), "correspondence settings")
    solve: DTSolveSection = option(DTSolveSection(), "mesh connectivity for the transfer's solves")
    desired: RRDesiredSection = option(RRDesiredSection(), "how the desired meshes are made")
    recovery: RRRecoverySection = option(RRRecoverySection(), "rig parameter recovery (eq. 3.5): weights, solver, "
                                                               "parameter choice, prior, loops")
    output: RROutputSection = option(RROutputSection(), "optional outputs")
    run: RunSection = option(RunSection(), "execution settings")

    def validate(self, where: str) -> None:
        pre = f"{where}." if where else ""
        s = self.source
        if (s.path is None) == (s.meshes is None):
            raise ConfigError(f"{pre}source: expected source.path (a rigged glTF) or source.meshes (a mesh "
                              f"sequence), got {'both' if s.path is not None else 'neither'}")
        if s.controllers is not None and s.path is None:
            raise ConfigError(f"{pre}source.controllers: only used with source.path (a rigged glTF), got "
                              f"{s.controllers}")
        if s.path is not None and s.reference is not None:
            raise ConfigError(f"{pre}source.reference: only used with source.meshes (a glTF's rest pose is its "
                              f"bind pose), got {s.reference}")
        check_frame_range(f"{pre}source", s.start, s.stop)
        if s.meshes is not None and self.markers.file is None and not self.markers.pairs:
            raise ConfigError(f"{pre}markers: a mesh-sequence source needs markers.file or markers.pairs (markers "
                              "from shared joint names need a rigged glTF source)")
