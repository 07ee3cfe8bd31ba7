"""Markers and Sumner-Popovic correspondence: closed-form cases, a brute-force pairing, real horse/camel."""
from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch

from torchretarget.core.errors import InputError, RetargetWarning
from torchretarget.transfer import correspond, load_markers, validate_markers
from torchretarget.transfer.correspondence import similarity_from_points
from torchretarget.transfer.gradients import face_normals


def sphere(n_lat=10, n_lon=16, radius=1.0):
    """A UV sphere with poles: closed, one component."""
    verts = [[0.0, radius, 0.0]]
    for i in range(1, n_lat):
        th = math.pi * i / n_lat
        for j in range(n_lon):
            ph = 2 * math.pi * j / n_lon
            verts.append([radius * math.sin(th) * math.cos(ph), radius * math.cos(th),
                          radius * math.sin(th) * math.sin(ph)])
    verts.append([0.0, -radius, 0.0])
    faces = []
    ring = lambda i, j: 1 + (i - 1) * n_lon + j % n_lon  # noqa: E731
    for j in range(n_lon):
        faces.append([0, ring(1, j + 1), ring(1, j)])
    for i in range(1, n_lat - 1):
        for j in range(n_lon):
            a, b, c, d = ring(i, j), ring(i, j + 1), ring(i + 1, j), ring(i + 1, j + 1)
            faces += [[a, b, c], [b, d, c]]
    last = len(verts) - 1
    for j in range(n_lon):
        faces.append([last, ring(n_lat - 1, j), ring(n_lat - 1, j + 1)])
    return torch.tensor(verts, dtype=torch.float64), torch.tensor(faces)


def _rot(seed):
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def test_similarity_closed_form():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(10, 3))
    r, s, t = _rot(1), 2.5, np.array([1.0, -2.0, 0.5])
    s2, r2, t2 = similarity_from_points(p, s * p @ r.T + t)
    assert s2 == pytest.approx(s) and np.allclose(r2, r) and np.allclose(t2, t)


def test_self_correspondence_under_similarity():
    v, f = sphere()
    r, s, t = _rot(2), 1.7, np.array([3.0, 0.0, -1.0])
    tv = torch.from_numpy(s * v.numpy() @ r.T + t)
    markers = torch.tensor([[0, 0], [20, 20], [50, 50], [90, 90], [130, 130]])
    c = correspond(v, f, tv, f, markers, progress=False)
    assert c.scale == pytest.approx(s, rel=1e-6)
    size = float((tv.max(0).values - tv.min(0).values).norm())
    assert float((c.deformed_source.double() - tv).abs().max()) < 1e-4 * size
    ident = torch.arange(f.shape[0])
    got = {tuple(p) for p in c.pairs.tolist()}
    assert {(i, i) for i in ident.tolist()} <= got
    assert c.orphans.numel() == 0 and c.unmatched_source.numel() == 0


def test_deforms_onto_a_different_shape_and_pairs_like_brute_force():
    v, f = sphere()
    # target: an ellipsoid with a bulge, same connectivity but we do not tell correspond that
    tv = v.clone() * torch.tensor([1.6, 0.8, 1.0], dtype=torch.float64)
    tv[:, 1] += 0.3 * torch.exp(-((tv[:, 0] - 1.0) ** 2 + tv[:, 2] ** 2) * 3)
    tf = f.clone()
    markers = torch.tensor([[0, 0], [len(v) - 1, len(v) - 1], [1 + 4 * 16, 1 + 4 * 16],
                            [1 + 4 * 16 + 8, 1 + 4 * 16 + 8], [1 + 4 * 16 + 4, 1 + 4 * 16 + 4]])
    c = correspond(v, f, tv, tf, markers, progress=False)
    diag = float((tv.max(0).values - tv.min(0).values).norm())
    assert c.fit_distance < 0.02 * diag
    # the markers are held exactly
    np.testing.assert_allclose(c.deformed_source[markers[:, 0]].numpy(), tv[markers[:, 1]].numpy(), atol=1e-5)
    # brute force of the pairing rule: closest compatible centroid within the threshold, both ways
    thr = 0.05 * diag
    sc = c.deformed_source.double()[f].mean(1)
    tc = tv[tf].mean(1)
    sn, tn = face_normals(c.deformed_source.double(), f), face_normals(tv, tf)
    want = set()
    for a, b, an, bn, flip in ((tc, sc, tn, sn, True), (sc, tc, sn, tn, False)):
        d = torch.cdist(a, b)
        for i in range(a.shape[0]):
            order = torch.argsort(d[i])
            for j in order[:16].tolist():
                if d[i, j] > thr:
                    break
                if float(an[i] @ bn[j]) > 0:
                    want.add((j, i) if flip else (i, j))
                    break
    assert {tuple(p) for p in c.pairs.tolist()} == want
    assert len(want) >= f.shape[0]


def test_markers_formats(tmp_path):
    cons = tmp_path / "m.cons"
    cons.write_text("3\n0, 5\n1 6\n2,7\n")
    assert load_markers(cons).tolist() == [[0, 5], [1, 6], [2, 7]]
    yml = tmp_path / "m.yml"
    yml.write_text("source:\n  reference: x.obj\nmarkers:\n  - \"0:5\"  # a comment\n  - [1, 6]\n  - '2:7'\n")
    assert load_markers(yml).tolist() == [[0, 5], [1, 6], [2, 7]]
    assert load_markers(["0:5", [1, 6], (2, 7)]).tolist() == [[0, 5], [1, 6], [2, 7]]
    assert load_markers(np.array([[0, 5], [1, 6]])).tolist() == [[0, 5], [1, 6]]
    cons.write_text("4\n0, 5\n1 6\n2,7\n")
    with pytest.raises(InputError, match="m.cons.*announces 4"):
        load_markers(cons)
    cons.write_text("3\n0, 5\n1 six\n2,7\n")
    with pytest.raises(InputError, match="m.cons, line 3"):
        load_markers(cons)
    with pytest.raises(InputError, match="not found"):
        load_markers(tmp_path / "none.cons")
    yml.write_text("markers: 5\n")
    with pytest.raises(InputError, match="m.yml"):
        load_markers(yml)


def test_markers_validation():
    m = torch.tensor([[0, 1], [2, 3], [4, 5], [4, 5]])
    assert validate_markers(m, 10, 10).tolist() == [[0, 1], [2, 3], [4, 5]]  # exact repeats dropped
    with pytest.raises(InputError, match="cons.*source vertex 10"):
        validate_markers(torch.tensor([[10, 1], [2, 3], [4, 5]]), 10, 10, source="my.cons")
    with pytest.raises(InputError, match="target vertex -1"):
        validate_markers(torch.tensor([[0, -1], [2, 3], [4, 5]]), 10, 10)
    with pytest.raises(InputError, match="at least 3"):
        validate_markers(torch.tensor([[0, 1], [2, 3]]), 10, 10)
    with pytest.raises(InputError, match="source vertex 0 is paired with several"):
        validate_markers(torch.tensor([[0, 1], [0, 3], [4, 5]]), 10, 10)


def test_bad_meshes():
    v, f = sphere()
    markers = torch.tensor([[0, 0], [20, 20], [50, 50]])
    bad = torch.cat([f, torch.tensor([[3, 3, 4]])])
    # a degenerate triangle is skipped with a warning saying so; the rest corresponds as before
    with pytest.warns(RetargetWarning, match="source_faces: 1 degenerate.*ignored"):
        c = correspond(v, bad, v, f, markers, progress=False)
    assert int(f.shape[0]) in c.unmatched_source.tolist()
    assert {(i, i) for i in range(f.shape[0])} <= {tuple(p) for p in c.pairs.tolist()}
    with pytest.raises(InputError, match="target_faces: every triangle is degenerate"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RetargetWarning)
        correspond(v, f, v, torch.tensor([[0, 0, 1], [2, 2, 2]]), markers, progress=False)
    # an extra triangle on an existing edge makes it non-manifold: warned, still solved
    extra_v = torch.cat([v, torch.tensor([[0.0, 1.5, 0.3]], dtype=torch.float64)])
    nm = torch.cat([f, torch.tensor([[int(f[0, 0]), int(f[0, 1]), len(v)]])])
    with pytest.warns(RetargetWarning, match="target_faces: 1 non-manifold"):
        c = correspond(v, f, extra_v, nm, markers, progress=False)
    assert c.pairs.shape[0] > 0
    with pytest.raises(InputError, match="target_vertices"):
        correspond(v, f, v[:, :2], f, markers, progress=False)


def test_unwelded_meshes_are_welded_for_the_solve():
    # flat-shaded exports repeat every vertex per triangle; without welding nothing would be adjacent
    v, f = sphere()
    uv = v[f.reshape(-1)]
    uf = torch.arange(uv.shape[0]).reshape(-1, 3)
    tv = v * torch.tensor([1.3, 0.9, 1.0], dtype=torch.float64)
    markers = torch.tensor([[0, 0], [20, 20], [50, 50], [90, 90], [130, 130]])
    welded = correspond(v, f, tv, f, markers, progress=False)
    # the unwelded source: marker vertex k of the welded mesh is corner index of its first use
    first_use = {int(x): i for i, x in reversed(list(enumerate(f.reshape(-1).tolist())))}
    um = torch.tensor([[first_use[int(s)], int(t)] for s, t in markers])
    c = correspond(uv, uf, tv, f, um, progress=False)
    np.testing.assert_allclose(c.deformed_source.numpy(), welded.deformed_source[f.reshape(-1)].numpy(), atol=1e-5)
    assert {tuple(p) for p in c.pairs.tolist()} == {tuple(p) for p in welded.pairs.tolist()}
    # without welding every triangle moves on its own: the copies of one vertex tear apart
    unwelded = correspond(uv, uf, tv, f, um, weld_tolerance=0.0, progress=False)

    def spread(d):
        return max(float((d[f.reshape(-1) == k] - d[f.reshape(-1) == k].mean(0)).norm(dim=1).max())
                   for k in range(len(v)))
    assert spread(c.deformed_source.double()) < 1e-9 < 1e-3 < spread(unwelded.deformed_source.double())


@pytest.mark.slow
def test_horse_camel_correspondence(shared_data):
    from torchretarget.io.mesh import load_mesh
    d = shared_data / "meshes" / "sumner"
    sv, sf = load_mesh(d / "horse_ref.obj")
    tv, tf = load_mesh(d / "camel_ref.obj")
    markers = load_markers(d / "horse_camel.cons")
    assert markers.shape == (107, 2)
    assert torch.equal(load_markers(d / "markers-horse-camel.yml")[:107], markers)  # same pairs, YAML spelling
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RetargetWarning)
        c = correspond(sv, sf, tv, tf, markers, progress=False)
    diag = float((tv.max(0).values - tv.min(0).values).norm())
    assert c.fit_distance < 0.005 * diag
    np.testing.assert_allclose(c.deformed_source[markers[:, 0]].numpy(), tv[markers[:, 1]].numpy(), atol=1e-5)
    assert c.orphans.numel() < 0.02 * tf.shape[0]
    assert c.unmatched_source.numel() < 0.02 * sf.shape[0]
    # paired triangles face the same way and lie close
    sc = c.deformed_source.double()[sf[c.pairs[:, 0]]].mean(1)
    tc = tv.double()[tf[c.pairs[:, 1]]].mean(1)
    assert float((sc - tc).norm(dim=1).max()) <= 0.05 * diag + 1e-9
    with pytest.raises(InputError, match="horse_camel.cons.*21887"):
        correspond(sv, sf, tv, tf, markers + torch.tensor([0, 21887]), marker_source=str(d / "horse_camel.cons"),
                   progress=False)
