"""A small BVH clip and the synthetic character as an AnimatedDrawings folder, written for the tests that run
``task: motion_to_drawing`` without shared data (tests/pipelines/test_motion_to_drawing.py,
tests/batch/test_interrupt.py)."""
import pathlib

import imageio.v3 as iio
import numpy as np
import yaml

# the synthetic character's joints under AnimatedDrawings' names
_RENAME = {"pelvis": "root", "neck": "torso", "head": "neck", "l_shoulder": "left_shoulder", "l_elbow": "left_elbow",
           "l_hand": "left_hand", "r_shoulder": "right_shoulder", "r_elbow": "right_elbow", "r_hand": "right_hand",
           "l_hip": "left_hip", "l_knee": "left_knee", "l_foot": "left_foot", "r_hip": "right_hip",
           "r_knee": "right_knee", "r_foot": "right_foot"}
_PARENT = {"root": None, "torso": "root", "neck": "torso", "left_shoulder": "torso", "left_elbow": "left_shoulder",
           "left_hand": "left_elbow", "right_shoulder": "torso", "right_elbow": "right_shoulder",
           "right_hand": "right_elbow", "left_hip": "root", "left_knee": "left_hip", "left_foot": "left_knee",
           "right_hip": "root", "right_knee": "right_hip", "right_foot": "right_knee"}


def _joint(name, offset, children, indent, end=None):
    pad = "  " * indent
    out = [f"{pad}JOINT {name}", f"{pad}{{", f"{pad}  OFFSET {offset[0]} {offset[1]} {offset[2]}",
           f"{pad}  CHANNELS 3 Zrotation Xrotation Yrotation"]
    for c in children:
        out += c(indent + 1)
    if end is not None:
        out += [f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET {end[0]} {end[1]} {end[2]}", f"{pad}  }}"]
    return out + [f"{pad}}}"]


def _chain(names, offsets, end):
    """Nested joints ``names[0] > names[1] > ...``, the last with an end site."""
    def build(i):
        return lambda indent: _joint(names[i], offsets[i], [build(i + 1)] if i + 1 < len(names) else [], indent,
                                     end if i + 1 == len(names) else None)
    return build(0)


# channel order of the file: Hips 6 (position, ZXY), then 3 per joint in file order
_JOINTS = ["Spine", "Neck", "LeftArm", "LeftForeArm", "LeftHand", "RightArm", "RightForeArm", "RightHand",
           "LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot"]


def write_bvh(path: pathlib.Path, n_frames: int = 4) -> None:
    """A y-up human (performer's left = +x, facing +z) whose left arm rises from hanging to horizontal
    and whose hips move 0.1 to the left per frame."""
    body = _chain(["Spine", "Neck"], [(0, 0.1, 0), (0, 0.5, 0)], (0, 0.2, 0))
    arms = [_chain(["LeftArm", "LeftForeArm", "LeftHand"], [(0.2, 0.45, 0), (0, -0.3, 0), (0, -0.25, 0)],
                   (0, -0.1, 0)),
            _chain(["RightArm", "RightForeArm", "RightHand"], [(-0.2, 0.45, 0), (0, -0.3, 0), (0, -0.25, 0)],
                   (0, -0.1, 0))]
    legs = [_chain(["LeftUpLeg", "LeftLeg", "LeftFoot"], [(0.1, 0, 0), (0, -0.45, 0), (0, -0.45, 0)], (0, 0, 0.1)),
            _chain(["RightUpLeg", "RightLeg", "RightFoot"], [(-0.1, 0, 0), (0, -0.45, 0), (0, -0.45, 0)],
                   (0, 0, 0.1))]
    spine = body(1)
    # the arms hang from the spine: insert them before the spine's closing brace
    spine = spine[:-1] + arms[0](2) + arms[1](2) + spine[-1:]
    lines = ["HIERARCHY", "ROOT Hips", "{", "  OFFSET 0 0 0",
             "  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"]
    lines += spine + legs[0](1) + legs[1](1) + ["}", "MOTION", f"Frames: {n_frames}", "Frame Time: 0.0333333"]
    for f in range(n_frames):
        values = [0.1 * f, 0.95, 0.0, 0, 0, 0]
        for name in _JOINTS:
            values += [90.0 * f / max(1, n_frames - 1), 0, 0] if name == "LeftArm" else [0, 0, 0]
        lines.append(" ".join(f"{v:g}" for v in values))
    path.write_text("\n".join(lines) + "\n")


def write_character(folder: pathlib.Path) -> dict:
    from torchretarget.synthetic.cartoon import synthetic_character

    ch = synthetic_character()
    folder.mkdir(parents=True)
    rgba = (ch.image.permute(1, 2, 0).clamp(0, 1).numpy() * 255).round().astype(np.uint8)
    iio.imwrite(folder / "texture.png", rgba)
    iio.imwrite(folder / "mask.png", (ch.mask.numpy() * 255).astype(np.uint8))
    joints = {_RENAME[n]: [float(x), float(y)] for n, (x, y) in ch.joints.items()}
    skeleton = [{"name": n, "loc": joints[n], "parent": _PARENT[n]} for n in _PARENT]
    (folder / "char_cfg.yaml").write_text(yaml.safe_dump({"width": rgba.shape[1], "height": rgba.shape[0],
                                                           "skeleton": skeleton}))
    return joints
