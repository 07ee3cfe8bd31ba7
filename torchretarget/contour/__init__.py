"""contour stage: outer contours, arc-length resampling, orientation, points against silhouettes."""
from .extract import outer_contours, resample_closed, signed_area
from .geometry import distance_to_silhouette, inside, nearest_on_contour, project_inside

__all__ = ["outer_contours", "resample_closed", "signed_area", "inside", "project_inside", "distance_to_silhouette",
           "nearest_on_contour"]
