"""sample_animation against an independent numpy glTF evaluator (tests/io/gltf_reference.py): a
feature file first (closed form at the first key, then every frame), then every clip of every file in
../shared/data/rigged/."""
import warnings

import numpy as np
import pytest
import torch

from torchretarget.core.errors import RetargetWarning
from torchretarget.rig import load_rig, sample_animation

from gltf_reference import Reference, feature_gltf

RIGGED = {"CesiumMan.glb": 1, "RiggedSimple.glb": 1, "Fox.glb": 3, "RobotExpressive.glb": 14,
          "QuaterniusCasualFemale.glb": 17}


def _max_error(rig, ref, anim, fps):
    with warnings.catch_warnings():
        warnings.simplefilter("error", RetargetWarning)  # the default rig drops nothing
        _, verts = sample_animation(rig.path, anim, fps=fps, rig=rig)
    times = ref.clip_times(anim, fps)
    assert len(times) == len(verts)
    want = np.stack([ref.vertices(anim, t) for t in times])
    return float(np.linalg.norm(verts.double().numpy() - want, axis=-1).max()) / rig.diagonal


def test_reference_closed_form_at_the_first_key(tmp_path):
    ref = Reference(feature_gltf(tmp_path / "features.glb"))
    rest = ref.accessor(ref.doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"])
    root = np.array(ref.nodes[0]["matrix"]).reshape(4, 4).T
    # first key: no rotation, no offset, unit scale, morph off, so both joints carry Root's matrix
    want = rest @ root[:3, :3].T + root[:3, 3]
    assert np.abs(ref.vertices(0, 0.0) - want).max() < 1e-6
    # the sparse morph target: vertices 10 and 11 only, 0.3 up (and +-0.1 in z) at weight 1
    target = ref.accessor(ref.doc["meshes"][0]["primitives"][0]["targets"][0]["POSITION"])
    assert np.abs(target[:10]).max() == 0 and np.allclose(target[10:, 1], 0.3)


def test_feature_file_matches_the_reference(tmp_path):
    path = feature_gltf(tmp_path / "features.glb")
    ref = Reference(path)
    rig = load_rig(path, dtype=torch.float64)
    # the camera's channel does not move the mesh: no parameter for it, and no warning
    assert not any(n.startswith("Camera") for n in rig.param_names)
    assert {"Upper.tx", "Lower.sx", "Strip.morph.Stretch"} <= set(rig.param_names)
    for fps in (30.0, 7.0):  # 7 fps: frames between keys, where STEP and CUBICSPLINE differ from LINEAR
        assert _max_error(rig, ref, 0, fps) < 1e-6


@pytest.mark.parametrize("name", sorted(RIGGED))
def test_every_clip_matches_the_reference(shared_data, name):
    path = shared_data / "rigged" / name
    rig = load_rig(path)
    ref = Reference(path)
    assert len(rig.model.animations) == RIGGED[name]
    errors = {a.name: _max_error(rig, ref, i, 15.0) for i, a in enumerate(rig.model.animations)}
    worst = max(errors, key=errors.get)
    assert errors[worst] < 1e-5, f"{name} {worst}: {errors[worst]:.2e} of the diagonal"
