"""mocap stage: BVH skeletons onto drawn characters (which BVH joint drives which character joint)."""
from .mapping import JointMapping, body_axes, load_joint_overrides, map_joints, parse_joint_name

__all__ = ["JointMapping", "body_axes", "load_joint_overrides", "map_joints", "parse_joint_name"]
