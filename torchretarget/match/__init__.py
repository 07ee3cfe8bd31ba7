"""match stage: shape context descriptors, chi-square costs, assignment with outliers, iterative matching."""
from .assign import SinkhornResult, hungarian_match, sinkhorn_match
from .shape_context import chi2_cost, contour_tangents, mean_pairwise_distance, shape_context
from .shape_match import ShapeMatch, match_shapes

__all__ = ["shape_context", "contour_tangents", "chi2_cost", "mean_pairwise_distance", "hungarian_match",
           "sinkhorn_match", "SinkhornResult", "match_shapes", "ShapeMatch"]
