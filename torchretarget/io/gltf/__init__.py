"""Skinned glTF 2.0 models in and out: meshes, node hierarchy, skins, morph targets, animations.

Reading uses pygltflib for the JSON and numpy for the accessors (byteStride, normalized integers,
sparse accessors, accessors without a bufferView). Buffers and images resolve inside the model's
folder (or from the GLB's binary chunk, or ``data:`` URIs); ``http(s)`` URIs and paths that escape
the folder are refused: nothing is downloaded.

Writing copies the model's JSON and buffers as they are, packs them into one GLB binary chunk and
appends a new animation (translation/rotation/scale channels of nodes, morph weights), so the
result opens in Blender and three.js like the original, with one more clip.

Convention: glTF's own: right-handed, y up, file units (usually metres); quaternions ``(x, y, z, w)``;
matrices column-major in the file, returned here as ordinary row-major ``(4, 4)`` numpy arrays
acting on column vectors.

The module is split where the ideas separate: :mod:`.read` (the data model and ``load_gltf``),
:mod:`.sample` (animation sampling) and :mod:`.write` (GLB out); the numpy quaternion and TRS
helpers live beside their torch twins in :mod:`torchretarget.core.rotations`. Every public name
stays importable from here.
"""
from ...core.rotations import matrix_to_quat, quat_to_matrix, trs_matrix
from .read import (GltfAnimation, GltfChannel, GltfMeshNode, GltfModel, GltfPrimitive, GltfSkin,  # noqa: F401
                   PathLike, _buffer_bytes, load_gltf, read_accessor, read_glb_raw)
from .sample import AnimationPose, animation_times, sample_channel, sample_pose
from .write import write_animated_gltf, write_glb

__all__ = ["GltfModel", "GltfMeshNode", "GltfPrimitive", "GltfSkin", "GltfAnimation", "GltfChannel", "AnimationPose",
           "load_gltf", "read_accessor", "sample_channel", "sample_pose", "animation_times", "quat_to_matrix",
           "matrix_to_quat", "trs_matrix", "write_animated_gltf", "write_glb", "read_glb_raw"]
