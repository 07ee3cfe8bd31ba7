"""Motion capture onto drawn characters: BVH joints mapped to a drawing's joints, projected on its plane."""
