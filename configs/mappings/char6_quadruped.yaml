# char6's four hip joints sit far from its root along a horizontal body: they turn with the root (null)
# instead of following the BVH's short pelvis segments, whose side view swings them about; the thighs
# then follow the BVH's hip-to-knee direction.
right_hip_b: null
left_hip_b: null
right_hip_f: null
left_hip_f: null
