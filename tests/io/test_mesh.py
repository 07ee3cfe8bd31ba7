"""OBJ/PLY/OFF reading keeps vertex order; sequences check topology; OBJ writing round-trips."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from torchretarget.core.errors import InputError
from torchretarget.io.mesh import load_mesh, load_mesh_sequence, resolve_mesh_paths, write_obj

TET_V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
TET_F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def _obj(path, v, f, extra=""):
    lines = [f"v {a} {b} {c}" for a, b, c in v] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f]
    path.write_text("\n".join(lines) + "\n" + extra)
    return path


def test_obj_roundtrip_keeps_order_and_duplicates(tmp_path):
    # a duplicated vertex (index 4 == index 0) must survive: no merging
    v = np.vstack([TET_V, TET_V[:1]])
    f = np.vstack([TET_F, [[4, 1, 2]]])
    p = write_obj(tmp_path / "out" / "tet.obj", torch.tensor(v), torch.tensor(f))
    lv, lf = load_mesh(p)
    assert lv.dtype == torch.float32 and lf.dtype == torch.int64
    assert lv.shape == (5, 3) and lf.shape == (5, 3)
    np.testing.assert_allclose(lv.numpy(), v, atol=1e-7)
    np.testing.assert_array_equal(lf.numpy(), f)
    assert not list((tmp_path / "out").glob(".*tmp*"))  # atomic write left nothing behind


def test_reverse_order_is_kept(tmp_path):
    v = TET_V[::-1].copy()
    f = 3 - TET_F
    lv, lf = load_mesh(_obj(tmp_path / "r.obj", v, f))
    np.testing.assert_allclose(lv.numpy(), v)
    np.testing.assert_array_equal(lf.numpy(), f)


def test_off_and_ply(tmp_path):
    off = tmp_path / "t.off"
    off.write_text("OFF\n4 4 0\n" + "\n".join(" ".join(map(str, r)) for r in TET_V) + "\n"
                   + "\n".join("3 " + " ".join(map(str, r)) for r in TET_F) + "\n")
    v, f = load_mesh(off)
    np.testing.assert_allclose(v.numpy(), TET_V)
    np.testing.assert_array_equal(f.numpy(), TET_F)
    import trimesh
    ply = tmp_path / "t.ply"
    trimesh.Trimesh(TET_V, TET_F, process=False).export(ply)
    v, f = load_mesh(ply)
    np.testing.assert_allclose(v.numpy(), TET_V)
    np.testing.assert_array_equal(f.numpy(), TET_F)


def test_quads_are_refused_or_split_but_never_silent_shape(tmp_path):
    p = tmp_path / "q.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n")
    try:
        v, f = load_mesh(p)
    except InputError as exc:
        assert "q.obj" in str(exc)
    else:  # trimesh triangulates polygons; the result must then be triangles over the same vertices
        assert f.shape[1] == 3 and v.shape == (4, 3)


@pytest.mark.parametrize("content, words", [
    (None, "not found"),
    ("", "cannot read"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\n", "faces"),
    ("this is not a mesh\n", "q"),
])
def test_bad_files_name_the_file(tmp_path, content, words):
    p = tmp_path / "bad.obj"
    if content is not None:
        p.write_text(content)
    with pytest.raises(InputError, match="bad.obj"):
        load_mesh(p)


def test_wrong_suffix(tmp_path):
    p = tmp_path / "mesh.stl.txt"
    p.write_text("x")
    with pytest.raises(InputError, match="mesh.stl.txt"):
        load_mesh(p)


def test_sequence_natural_sort_and_topology(tmp_path):
    for i in (10, 2, 1):
        _obj(tmp_path / f"pose-{i}.obj", TET_V * i, TET_F)
    seq, f = load_mesh_sequence(tmp_path)
    assert seq.shape == (3, 4, 3)
    np.testing.assert_allclose(seq[:, 1, 0].numpy(), [1, 2, 10])  # natural order: 1, 2, 10
    seq2, _ = load_mesh_sequence(str(tmp_path / "pose-*.obj"))
    assert torch.equal(seq, seq2)
    seq3, _ = load_mesh_sequence([tmp_path / "pose-10.obj", tmp_path / "pose-1.obj"])
    np.testing.assert_allclose(seq3[:, 1, 0].numpy(), [10, 1])  # a list keeps its order
    _obj(tmp_path / "pose-3.obj", TET_V, TET_F[:, [0, 2, 1]])
    with pytest.raises(InputError, match="pose-3.obj"):
        load_mesh_sequence(tmp_path)
    (tmp_path / "pose-3.obj").unlink()
    _obj(tmp_path / "pose-4.obj", np.vstack([TET_V, [[2, 2, 2]]]), TET_F)
    with pytest.raises(InputError, match="pose-4.obj.*4 vertices|pose-4.obj"):
        load_mesh_sequence(tmp_path)
    with pytest.raises(InputError, match="no mesh file"):
        resolve_mesh_paths(str(tmp_path / "nothing-*.obj"))


def test_write_obj_validates(tmp_path):
    with pytest.raises(InputError, match="vertices"):
        write_obj(tmp_path / "x.obj", torch.zeros(4, 2), torch.tensor(TET_F))
    with pytest.raises(InputError, match="faces"):
        write_obj(tmp_path / "x.obj", torch.tensor(TET_V), torch.tensor(TET_F) + 1)
    assert not (tmp_path / "x.obj").exists()


def test_real_horse(shared_data):
    d = shared_data / "meshes" / "sumner"
    v, f = load_mesh(d / "horse_ref.obj")
    assert v.shape == (8431, 3) and f.shape[1] == 3 and int(f.max()) == 8430
    seq, f2 = load_mesh_sequence(sorted(d.glob("horse-0[1-3].obj")))
    assert seq.shape == (3, 8431, 3) and torch.equal(f, f2)
    # poses differ from the reference but share its vertex order (a galloping horse, not a shuffle)
    step = (seq[0] - v).norm(dim=1)
    assert 0 < float(step.median()) < 0.2 * float((v.max(0).values - v.min(0).values).norm())
