"""contour stage."""
