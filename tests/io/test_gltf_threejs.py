"""sample_animation against three.js r187 (GLTFLoader + AnimationMixer in Node) where the spec's
reading is open: RobotExpressive's skinned hands under a transformed node (scale 100, rotated) and
its rigid parts parented to bones. Also a file we write, played back by three.js."""
import numpy as np
import pytest

from node_tools import run_js
from torchretarget.rig import load_rig, sample_animation, save_animation


def _three(path, animation, times):
    out = run_js("three_vertices.mjs", path, animation, *(repr(float(t)) for t in times), package="three")
    return np.asarray(out["frames"], dtype=np.float64).reshape(len(times), -1, 3)


@pytest.mark.parametrize("name", ["RobotExpressive.glb", "QuaterniusCasualFemale.glb"])
def test_every_robot_clip_plays_as_in_threejs(shared_data, name):
    path = shared_data / "rigged" / name
    rig = load_rig(path)
    clips = rig.model.animations if name.startswith("Robot") else rig.model.animations[::4]
    worst = {}
    for anim in clips:
        _, verts = sample_animation(path, anim.name, fps=4.0, rig=rig)
        times = anim.start + np.arange(len(verts)) / 4.0
        three = _three(path, anim.name, times)
        worst[anim.name] = float(np.linalg.norm(three - verts.double().numpy(), axis=-1).max()) / rig.diagonal
    bad = {k: v for k, v in worst.items() if v > 1e-5}
    assert not bad, f"{name}: clips off three.js by more than 1e-5 of the diagonal: {bad}"


def test_threejs_plays_what_we_write(shared_data, tmp_path):
    path = shared_data / "rigged" / "RobotExpressive.glb"
    rig = load_rig(path)
    params = rig.params_from_animation("Wave", fps=5.0)
    params[:, rig.param_names.index("Head#13.morph.Surprised")] = 0.7  # a morph channel too
    out = save_animation(rig, tmp_path / "wave.glb", params, fps=5.0)
    times = np.arange(len(params)) / 5.0
    three = _three(out, "retargeted", times)
    want = rig.forward(params).vertices.double().numpy()
    assert np.linalg.norm(three - want, axis=-1).max() < 1e-5 * rig.diagonal
