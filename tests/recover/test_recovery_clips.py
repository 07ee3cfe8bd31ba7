"""Recovery on every clip of every file in ../shared/data/rigged/ with the file's default rig and
recover_rig_params's DEFAULT settings (ws = 5e-4, see recover/energy.py for how it follows from the
thesis's 0.01): the meshes are the clip as glTF plays it, frame 0 is given, and the first FRAMES
frames of each clip (a subset, to keep this to a couple of CPU minutes; it holds the fast frames that
failed before: RobotExpressive Punch's 7, Casual Female Jump's 1 and 6, Run's 11) come back within
0.5 % of the diagonal, the mean of the frames' worst below 0.1 % (issue 11's targets). The whole
clips: ``python scripts/bench_rig_recovery.py --only-clips`` (figures in docs/rigs.md).
"""
import pytest

from torchretarget import recover_rig_params
from torchretarget.rig import load_rig, sample_animation

FILES = ["CesiumMan.glb", "RiggedSimple.glb", "Fox.glb", "RobotExpressive.glb", "QuaterniusCasualFemale.glb"]
FRAMES = 12


@pytest.mark.parametrize("name", FILES)
def test_every_clip_recovers_with_the_default_rig_and_settings(shared_data, name):
    path = shared_data / "rigged" / name
    rig = load_rig(path)
    worst, means = {}, {}
    for anim in rig.model.animations:
        params, verts = sample_animation(path, anim.name, fps=30.0, rig=rig)
        res = recover_rig_params(rig, verts[:FRAMES], params[0], progress=False)
        err = res.relative_error[1:]
        worst[anim.name], means[anim.name] = float(err.max()), float(err.mean())
    bad = {k: f"{worst[k]:.2%} worst, {means[k]:.3%} mean" for k in worst
           if worst[k] > 0.005 or means[k] >= 0.001}
    assert not bad, f"{name}: {bad}"
