"""Every YAML and Python block of README.md and docs/*.md, tried as a new user would (small mode where needed).

A block's fence says what it is: ```` ```python ```` runs (in a scratch folder, with the inputs its
text names prepared by :data:`PRELUDES`, and the substitutions of :data:`SMALL` that shorten clips);
```` ```python listing ```` is a signature or output listing (shapes in argument places) and is only
read; ```` ```yaml ```` is a config (validated by the typed loader, every input path checked, paths
relative to the repository root as the docs write them), a keys file (``refine --keys``), a
controllers file (loaded onto a rig) or, in docs/mocap.md, a joint-mapping overrides file. Blocks that need the shared data skip without it.
"""
from __future__ import annotations

import pathlib
import re

import pytest
import yaml

ROOT = pathlib.Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
DOCS = [ROOT / "README.md"] + sorted((ROOT / "docs").glob("*.md"))
_FENCE = re.compile(r"^```(python|yaml)([^\n]*)\n(.*?)^```", re.S | re.M)


def _blocks(path: pathlib.Path):
    """``(line, language, tags, code)`` of each YAML and Python block of ``path``."""
    text = path.read_text(encoding="utf-8")
    for m in _FENCE.finditer(text):
        yield text[:m.start()].count("\n") + 1, m.group(1), m.group(2).split(), m.group(3)


def _links(tmp: pathlib.Path, names: dict) -> None:
    for name, target in names.items():
        dst = tmp / name
        dst.parent.mkdir(parents=True, exist_ok=True)
        if not target.exists():
            pytest.skip(f"{target} (shared data) is absent")
        dst.symlink_to(target)


def _readme(tmp):
    kenney = DATA / "cartoon" / "kenney-toon"
    _links(tmp, {"CesiumMan.glb": DATA / "rigged" / "CesiumMan.glb",
                 "RobotExpressive.glb": DATA / "rigged" / "RobotExpressive.glb",
                 "QuaterniusCasualFemale.glb": DATA / "rigged" / "QuaterniusCasualFemale.glb",
                 **{f"clips/walk/walk{i}.png": kenney / f"maleAdventurer_walk{i}.png" for i in range(3)}})
    # deformation transfer's inputs: two small rigged cylinders, a bent pose, markers at the rings
    import torch

    from torchretarget.rig import load_rig
    from torchretarget.synthetic.rig import rigged_cylinder_glb

    rigged_cylinder_glb(tmp / "src.glb")
    rigged_cylinder_glb(tmp / "tgt.glb", rings=9, sides=8, seed=1)
    src, tgt = load_rig(tmp / "src.glb"), load_rig(tmp / "tgt.glb")
    p = src.default_params().repeat(2, 1)
    p[1, src.param_names.index("Middle.rz")] = 0.5
    src_poses = src.forward(p).vertices.detach()
    src_ref, tgt_ref = src_poses[0], tgt.forward(tgt.default_params()).vertices[0].detach()
    ends = [int(torch.argmin(src_ref[:, 1])), int(torch.argmax(src_ref[:, 1]))]
    markers = [[s, int(torch.cdist(src_ref[s][None] / src.diagonal, tgt_ref / tgt.diagonal).argmin())]
               for s in ends + list(range(0, src_ref.shape[0], 17))]
    return {"src_ref": src_ref, "src_poses": src_poses, "src_faces": src.faces, "tgt_ref": tgt_ref,
            "tgt_faces": tgt.faces, "markers": torch.tensor(markers)}


def _rigs(tmp):
    _links(tmp, {"CesiumMan.glb": DATA / "rigged" / "CesiumMan.glb"})
    return {}


def _rig_retarget(tmp):
    _links(tmp, {"RobotExpressive.glb": DATA / "rigged" / "RobotExpressive.glb",
                 "QuaterniusCasualFemale.glb": DATA / "rigged" / "QuaterniusCasualFemale.glb"})
    return {}


def _transfer(tmp):
    sumner = DATA / "meshes" / "sumner"
    _links(tmp, {"horse_ref.obj": sumner / "horse_ref.obj", "camel_ref.obj": sumner / "camel_ref.obj",
                 "horse_camel.cons": sumner / "horse_camel.cons",
                 **{f"horse-0{i}.obj": sumner / f"horse-0{i}.obj" for i in (1, 2, 3, 4)}})  # 4 of the 10 poses
    return {}


PRELUDES = {"README.md": _readme, "rigs.md": _rigs, "rig_retarget.md": _rig_retarget, "transfer.md": _transfer}
# (file, text in the block) -> the small-mode text; each must be found, so a changed doc fails here
SMALL = {
    "README.md": [
        ("synthetic_cartoon(n_frames=24)", "synthetic_cartoon(n_frames=6)"),
        ('tr.sample_animation("CesiumMan.glb", fps=30)',
         'tr.sample_animation("CesiumMan.glb", fps=30); params, verts = params[:2], verts[:2]'),
        ('animation="Walking")', 'animation="Walking", stop=2)'),
    ],
    "rigs.md": [('fps=30)   # (61, 84)', 'fps=30); params, verts = params[:2], verts[:2]  # (61, 84)')],
    "rig_retarget.md": [("stop=12,", "stop=2,")],
}


def _check_config(data: dict, tmp: pathlib.Path) -> None:
    from torchretarget.config import config_from_data
    from torchretarget.config.loader import check_inputs

    if "../shared/data" in yaml.safe_dump(data) and not DATA.is_dir():
        pytest.skip(f"{DATA} (shared data) is absent")
    cfg = config_from_data(data, ROOT, source="doc block")
    check_inputs(cfg)


@pytest.mark.parametrize("path", DOCS, ids=[str(p.relative_to(ROOT)) for p in DOCS])
def test_doc_blocks(path, tmp_path, monkeypatch):
    """The page's blocks in order, Python ones in one namespace (a later block uses an earlier one's names)."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("TQDM_DISABLE", "1")
    namespace = None
    for line, lang, tags, code in _blocks(path):
        where = f"{path.name}:{line}"
        unknown = set(tags) - {"listing", "sketch"}
        assert not unknown, f"{where}: unknown block tags {sorted(unknown)}"
        if "listing" in tags:  # a signature or an output listing: shapes where values go
            assert lang == "python", f"{where}: only Python blocks may be listings"
            continue
        if lang == "yaml":
            _check_yaml(code, tmp_path, where)
            continue
        if "sketch" in tags:  # real code on the reader's own inputs, which the test does not make
            compile(code, where, "exec")
            continue
        for old, new in SMALL.get(path.name, []):
            if old in code:
                code = code.replace(old, new)
        if namespace is None:
            namespace = {"__name__": "__doc_block__"}
            if path.name in PRELUDES:
                namespace.update(PRELUDES[path.name](tmp_path))
        exec(compile(code, where, "exec"), namespace)
    for old, _ in SMALL.get(path.name, []):  # every small-mode substitution still finds its text
        assert old in path.read_text(encoding="utf-8"), f"{path.name}: small mode expects {old!r}"


def test_every_block_is_seen():
    """The fence pattern finds every python/yaml fence of the docs (a typo'd fence would escape the test)."""
    for path in DOCS:
        text = path.read_text(encoding="utf-8")
        fences = len(re.findall(r"^```(?:python|yaml)", text, re.M))
        assert fences == len(list(_blocks(path))), path.name


def _check_yaml(code: str, tmp_path: pathlib.Path, where: str) -> None:
    data = yaml.safe_load(code)
    assert isinstance(data, dict) and data, f"{where}: a YAML block holds a mapping"
    if "task" in data:
        _check_config(data, tmp_path)
    elif "controllers" in data:  # docs/rigs.md: a controllers file on RobotExpressive's skeleton
        _links(tmp_path, {"robot.glb": DATA / "rigged" / "RobotExpressive.glb"})
        from torchretarget.rig import load_rig
        (tmp_path / "controllers.yaml").write_text(code)
        rig = load_rig(tmp_path / "robot.glb", tmp_path / "controllers.yaml")
        want = {"Hips.tx", "UpperLeg.L.sy", "arm_l.x", "arm_l.pole_z", "spine_bend", "Head#13.morph.Sad"}
        assert want <= set(rig.param_names), where
    elif where.startswith("mocap.md:"):  # a joint-mapping overrides file, on ad-fair1-dab.bvh and char1
        from torchretarget.io.bvh import load_bvh
        from torchretarget.io.characters import read_animated_drawing
        from torchretarget.mocap import load_joint_overrides, map_joints
        clip, char = DATA / "motion" / "bvh" / "ad-fair1-dab.bvh", DATA / "characters" / "animated-drawings" / "char1"
        if not (clip.exists() and char.is_dir()):
            pytest.skip(f"{clip} or {char} (shared data) is absent")
        bvh, ch = load_bvh(clip), read_animated_drawing(char)
        (tmp_path / "mapping.yaml").write_text(code)
        overrides = load_joint_overrides(tmp_path / "mapping.yaml", bvh.names, list(ch.joints))
        mapping = map_joints(bvh, list(ch.joints), ch.parents, overrides=overrides)
        assert overrides and all(mapping.reasons[j] == "override" for j in overrides), where
    else:  # a refine --keys file
        from torchretarget.core.keyframes import keys_from_file
        (tmp_path / "edits.yaml").write_text(code)
        assert keys_from_file(tmp_path / "edits.yaml"), where
