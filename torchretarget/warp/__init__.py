"""warp stage: thin-plate splines (tps); the ARAP names (arap.py) are added here by their owner."""
from .tps import TPS, TPSPrecomputation, TPSSolution, bending_energy, fit_tps, tps_precompute, tps_solve, tps_transform

__all__ = ["TPS", "fit_tps", "tps_transform", "bending_energy", "tps_precompute", "tps_solve", "TPSPrecomputation",
           "TPSSolution"]
