"""The rig's rotations: they live in :mod:`torchretarget.core.rotations` (with their numpy twins for
glTF files); re-exported here, where the rig and its users import them."""
from ..core.rotations import (axis_angle_to_matrix, matrix_to_axis_angle, matrix_to_quaternion,  # noqa: F401
                              quaternion_to_matrix, rotation_between, skew, unwrap_axis_angle)
