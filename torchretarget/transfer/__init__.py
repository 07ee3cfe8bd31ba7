"""transfer stage: marker correspondence and deformation transfer (E1..E5, E6 hooks).

Public API::

    load_markers, validate_markers                       # .cons, YAML, inline pairs
    shared_joint_markers                                 # pairs from the joints two rigs name alike
    deformation_gradients, gradient_operator             # per-triangle Q with the fourth vertex
    correspond, identity_correspondence, Correspondence  # Sumner and Popovic's correspondence
    deformation_transfer, DeformationTransfer, TransferWeights
"""
from .correspondence import Correspondence, correspond, identity_correspondence
from .deformation_transfer import DeformationTransfer, TransferWeights, deformation_transfer
from .gradients import deformation_gradients, fourth_vertices, gradient_operator
from .markers import load_markers, shared_joint_markers, validate_markers

__all__ = ["Correspondence", "correspond", "identity_correspondence", "DeformationTransfer", "TransferWeights",
           "deformation_transfer", "deformation_gradients", "fourth_vertices", "gradient_operator", "load_markers",
           "shared_joint_markers", "validate_markers"]
