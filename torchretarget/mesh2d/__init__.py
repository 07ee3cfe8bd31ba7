"""mesh2d stage."""
