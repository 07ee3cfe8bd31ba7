"""Config of ``task: rig_recovery``: a rigged glTF model plus desired meshes -> rig parameters per frame
(thesis section 3.2, equations 3.5-3.8)."""
from __future__ import annotations

import dataclasses
import pathlib
from dataclasses import dataclass
from typing import Dict, List, Literal, Optional, Union

from ..core.errors import ConfigError
from .common import RunSection, check_frame_range
from .schema import option


@dataclass
class RigModelSection:
    """The rigged character whose parameters are recovered."""

    path: Optional[pathlib.Path] = option(None, "skinned glTF/GLB model; null builds the synthetic rigged cylinder "
                                                "(written into the run folder as model.glb)")
    controllers: Optional[pathlib.Path] = option(None, "controllers YAML on top of the model's skeleton; null: the "
                                                       "default rig (FK for every joint, root translation, the "
                                                       "translations and scales the file's animations drive, "
                                                       "morphs)")


@dataclass
class DesiredSection:
    """The meshes the rig should reproduce, in the model's vertex order."""

    meshes: Optional[Union[pathlib.Path, List[pathlib.Path]]] = option(
        None, "mesh sequence (OBJ/PLY/OFF: a folder, a glob or a list); null: a glTF animation (animation_file)")
    animation_file: Optional[pathlib.Path] = option(None, "glTF/GLB whose animation, evaluated exactly (every "
                                                          "channel), gives the meshes; null: the model itself")
    animation: Optional[str] = option(None, "animation name; null: the first")
    fps: float = option(30.0, "sampling rate of the glTF animation, frame rate of mesh sequences and of the output",
                        min=0, exclusive_min=True)
    start: int = option(0, "first frame used", min=0)
    stop: Optional[int] = option(None, "frame after the last one used (null: to the end)", min=1)
    step: int = option(1, "use every step-th frame", min=1)


@dataclass
class FirstFrameSection:
    """The first frame's parameters (given, not solved: the thesis's user-specified first frame)."""

    source: Literal["auto", "animation", "default", "solve"] = option(
        "auto", "'animation': the desired glTF animation's first frame as parameters of the rig (the model's own "
                "file); 'default': the rig's rest parameters; 'solve': recover frame 0 starting from the rest "
                "parameters; 'auto': 'animation' when possible, else 'solve'")
    values: Dict[str, float] = option({}, "parameter name -> value overriding the first frame's parameters")


@dataclass
class RecoverySection:
    """The energy Em + wu Eu + ws Es and its LBFGS solve."""

    wu: float = option(5000.0, "weight of the bone-length term Eu (thesis: 5000, a near-hard constraint)", min=0)
    ws: float = option(5e-4, "weight of the temporal term Es in squared percent of the diagonal per squared "
                              "radian (or per squared 10 % of the diagonal for translations); the thesis's 0.01 "
                              "(Em summed over a Maya model's vertices in cm^2, angles in degrees) is 8.2 / V "
                              "here for a V-vertex model 2 m across, 5e-4 for 16 000 vertices (docs/rigs.md)",
                       min=0)
    solve: List[str] = option([], "parameters, controllers or glob patterns solved for (the thesis's relevant "
                                  "controllers, Table 4.1); empty: all; the others are held at the first frame")
    mode: Literal["per_frame", "clip"] = option("per_frame", "solve frames one after the other (warm started) or "
                                                             "all together")
    max_iter: int = option(100, "LBFGS iterations per frame", min=1)
    clip_max_iter: int = option(500, "LBFGS iterations of the joint solve in clip mode", min=1)
    tolerance: float = option(1e-5, "stop when the energy (squared percent of the diagonal) changes less", min=0)
    history_size: int = option(20, "LBFGS memory", min=1)
    warm_start: Literal["previous", "extrapolate"] = option("extrapolate", "initial guess: the previous frame, or "
                                                                           "constant-velocity extrapolation")
    precondition: Literal["gauss_newton", "diagonal", "none"] = option(
        "gauss_newton", "change of variables for LBFGS: whiten the frame's Gauss-Newton matrix at the warm start "
                        "(few iterations), scale by the diagonal curvature at the first frame, or none")

    def solver_kwargs(self) -> dict:
        """These options as keyword arguments of :func:`torchretarget.recover.recover_rig_params` (an empty
        ``solve`` is its ``None``: every parameter)."""
        return {f.name: (getattr(self, f.name) or None) if f.name == "solve" else getattr(self, f.name)
                for f in dataclasses.fields(RecoverySection)}


# the Python API's name of the section (recover_rig_params's defaults are read from it)
RecoveryOptions = RecoverySection


@dataclass
class RigRecoveryOutputSection:
    """What is written besides rig_params.json, recovered.npz and metrics.json."""

    glb: bool = option(True, "write retargeted.glb: the model with the recovered animation")
    animation_name: str = option("recovered", "name of the animation added to retargeted.glb")
    curves: bool = option(True, "write param_curves.png")
    max_curves: int = option(64, "plot at most this many parameters (those that move most)", min=1)


@dataclass
class RigRecoveryConfig:
    """Top level of a ``task: rig_recovery`` config."""

    task: Literal["rig_recovery"] = option("rig_recovery", "which pipeline runs")
    name: str = option("rig_recovery", "name of the run (used for default output folder names)")
    model: RigModelSection = option(RigModelSection(), "the rigged model")
    desired: DesiredSection = option(DesiredSection(), "the meshes to reproduce")
    first_frame: FirstFrameSection = option(FirstFrameSection(), "the given first frame")
    recovery: RecoverySection = option(RecoverySection(), "energy weights and solver")
    output: RigRecoveryOutputSection = option(RigRecoveryOutputSection(), "optional outputs")
    run: RunSection = option(RunSection(), "execution settings")

    def validate(self, where: str) -> None:
        if self.desired.meshes is not None and self.desired.animation_file is not None:
            raise ConfigError(f"{where + '.' if where else ''}desired: give meshes or animation_file, not both")
        check_frame_range(f"{where + '.' if where else ''}desired", self.desired.start, self.desired.stop)
