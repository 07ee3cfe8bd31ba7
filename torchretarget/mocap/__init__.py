"""mocap stage: BVH skeletons onto drawn characters (which BVH joint drives which character joint), projected
on the drawing's plane."""
from .mapping import JointMapping, body_axes, load_joint_overrides, map_joints, parse_joint_name
from .projection import project_motion

__all__ = ["JointMapping", "body_axes", "load_joint_overrides", "map_joints", "parse_joint_name", "project_motion"]
