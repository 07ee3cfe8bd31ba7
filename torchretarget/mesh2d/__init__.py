"""mesh2d stage: silhouette triangulation, handles, motion mapping."""
from .handles import BarycentricHandles, constraint_matrix, handle_positions, locate_points, vertex_handles
from .motion import map_motion, motion_scale
from .triangulate import Mesh2D, signed_areas, triangulate_silhouette

__all__ = ["Mesh2D", "triangulate_silhouette", "signed_areas", "BarycentricHandles", "locate_points",
           "vertex_handles", "constraint_matrix", "handle_positions", "map_motion", "motion_scale"]
