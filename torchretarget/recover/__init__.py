"""Rig parameter recovery: the energy of the thesis (3.5)-(3.8), bounds, and the LBFGS solvers."""
from .bounds import SoftBounds
from .energy import RecoveryEnergy
from .first_frame import first_frame_params, settle_first_frame, solve_first_frame
from .recovery import RecoveryResult, recover_rig_params

__all__ = ["recover_rig_params", "first_frame_params", "solve_first_frame", "settle_first_frame", "RecoveryResult", "RecoveryEnergy",
           "SoftBounds"]
