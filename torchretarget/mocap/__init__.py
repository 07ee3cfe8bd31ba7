"""mocap stage: BVH skeletons onto drawn characters (which BVH joint drives which character joint)."""
from .mapping import JointMapping, load_joint_overrides, map_joints, parse_joint_name

__all__ = ["JointMapping", "load_joint_overrides", "map_joints", "parse_joint_name"]
