"""Deformation transfer: identity, the temporal term E5, multi-component terms, real horse/camel and cat/lion."""
from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import scipy.sparse.linalg as spla
import torch

from torchretarget.core.errors import InputError, RetargetWarning
from torchretarget.transfer import (Correspondence, DeformationTransfer, TransferWeights, correspond,
                                    deformation_transfer, identity_correspondence, load_markers)
from torchretarget.transfer.deformation_transfer import edge_length_distortion, jitter


def tube(n_ring=10, n_len=12, radius=0.3, length=2.0, offset=(0.0, 0.0, 0.0)):
    """An open cylinder along y: vertices (n_ring*n_len, 3), faces (2*n_ring*(n_len-1), 3)."""
    a = torch.arange(n_ring, dtype=torch.float64) * 2 * math.pi / n_ring
    y = torch.linspace(0, length, n_len, dtype=torch.float64)
    v = torch.stack([radius * torch.cos(a)[None].expand(n_len, -1), y[:, None].expand(-1, n_ring),
                     radius * torch.sin(a)[None].expand(n_len, -1)], -1).reshape(-1, 3)
    v = v + torch.tensor(offset, dtype=torch.float64)
    f = []
    for i in range(n_len - 1):
        for j in range(n_ring):
            a0, a1 = i * n_ring + j, i * n_ring + (j + 1) % n_ring
            b0, b1 = a0 + n_ring, a1 + n_ring
            f += [[a0, b0, a1], [a1, b0, b1]]
    return v, torch.tensor(f, dtype=torch.int64)


def bend(v, angle, length=2.0):
    """Bend a tube about the z axis: height y turns by angle * y / length around its base."""
    phi = angle * v[:, 1] / length
    x, y = v[:, 0], v[:, 1]
    c, s = torch.cos(phi), torch.sin(phi)
    # rotate the ring's cross-section with the centre line, which follows an arc
    r = length / angle if abs(angle) > 1e-9 else None
    if r is None:
        return v.clone()
    cx, cy = r * (1 - c), r * s
    out = v.clone()
    out[:, 0] = cx + x * c
    out[:, 1] = cy - x * s
    return out


def bend_clip(v, n_frames=12, amp=1.2):
    return torch.stack([bend(v, amp * math.sin(2 * math.pi * f / n_frames) + 1e-3) for f in range(n_frames)])


def size(v):
    return float((v.max(0).values - v.min(0).values).norm())


def test_identity_reproduces_poses_synthetic():
    v, f = tube()
    clip = bend_clip(v) + torch.tensor([0.5, -1.0, 2.0], dtype=torch.float64)  # translation must follow too
    out = deformation_transfer(v, clip, f, v, f, correspondence=identity_correspondence(v, f), w5=0.0,
                               progress=False)
    assert out.shape == clip.shape
    assert float((out.double() - clip).abs().max()) < 1e-6 * size(v)


def test_identity_static_clip_with_temporal_term():
    # E5 pulls towards the previous frame; on a still clip every frame must still be exact
    v, f = tube()
    pose = bend(v, 0.9)
    clip = pose.expand(5, -1, -1).clone()
    dt = DeformationTransfer(v, f, v, f, identity_correspondence(v, f), TransferWeights(w5=1.0))
    out = dt.transfer(clip, initial=pose, progress=False)
    assert float((out.double() - clip).abs().max()) < 1e-5 * size(v)


def test_schur_solve_matches_full_system():
    v, f = tube()
    corr = identity_correspondence(v, f)
    # drop some pairs so that orphans, E2 and the non-eliminated fourth vertices are exercised
    keep = torch.ones(f.shape[0], dtype=torch.bool)
    keep[10:30] = False
    corr.pairs = corr.pairs[keep]
    dt = DeformationTransfer(v, f, v, f, corr, TransferWeights(w5=0.7))
    assert dt.stats["orphans"] == 20 and dt.stats["factored_unknowns"] < dt.stats["unknowns"]
    pose, prev = bend(v, 0.8), bend(v, 0.6)
    got = dt.solve_frame(pose, previous=prev).numpy()
    # naive reference: solve the full system (all fourth vertices kept) with a plain LU
    inputs, wt = dt.frame_inputs(dt.source_gradients(pose)[0], prev.numpy())
    A, op, const = dt.system(wt)
    y = spla.splu(A.tocsc()).solve(op @ inputs + const)
    nv = v.shape[0]
    free = np.ones(nv, dtype=bool)
    free[dt._pin] = False
    full = np.empty((nv, 3))
    full[dt._pin] = dt._y_pin
    full[free] = y[:free.sum()]
    full += got.mean(0) - full.mean(0)  # same translation rule
    np.testing.assert_allclose(got, full, atol=1e-9 * size(v))


def test_temporal_term_reduces_jitter():
    v, f = tube()
    clean = bend_clip(v, n_frames=16, amp=0.8)
    g = torch.Generator().manual_seed(0)
    noisy = clean.clone()
    # jitter: each frame's tube gets a random extra bend (a pose-level wobble, as in noisy capture)
    for i in range(noisy.shape[0]):
        extra = 0.15 * float(torch.randn(1, generator=g))
        noisy[i] = bend(v, 0.8 * math.sin(2 * math.pi * i / 16) + 1e-3 + extra)
    corr = identity_correspondence(v, f)
    jit, fit = [], []
    for w5 in (0.0, 1.0, 4.0):
        out = deformation_transfer(v, noisy, f, v, f, correspondence=corr, w5=w5, initial=noisy[0],
                                   progress=False).double()
        jit.append(jitter(out))
        fit.append(float((out - clean).norm(dim=-1).mean()))
    assert jit[0] == pytest.approx(jitter(noisy), rel=1e-3)  # w5 = 0 reproduces the noisy clip
    assert jit[0] > jit[1] > jit[2]
    assert jit[1] < 0.8 * jit[0]
    # the fit stays close: within the noise's own size of the clean clip
    noise = float((noisy - clean).norm(dim=-1).mean())
    assert fit[1] < 1.5 * noise and fit[2] < 3.0 * noise


def test_backward_term_hook_mirrors_the_forward_term():
    # E6 (issue 6) enters through solve_frame(next=..., alpha=...): with w5 = w6 it mirrors E5 exactly
    v, f = tube()
    dt = DeformationTransfer(v, f, v, f, identity_correspondence(v, f), TransferWeights(w5=1.0, w6=1.0))
    pose, other = bend(v, 0.9), bend(v, 0.3)
    fwd = dt.solve_frame(pose, previous=other, alpha=1.0)
    bwd = dt.solve_frame(pose, next=other, alpha=0.0)
    both = dt.solve_frame(pose, previous=other, next=other, alpha=0.5)
    np.testing.assert_allclose(fwd.numpy(), bwd.numpy(), atol=1e-9)
    np.testing.assert_allclose(fwd.numpy(), both.numpy(), atol=1e-9)
    assert len(dt._solvers) == 1  # one factor: the total temporal weight w5*alpha + w6*(1-alpha) is the same
    # the pulled frame lies between the source pose and the neighbour
    alone = dt.solve_frame(pose)
    d_alone, d_fwd = float((alone.double() - other).norm()), float((fwd.double() - other).norm())
    assert float((alone.double() - pose).abs().max()) < 1e-6 and d_fwd < d_alone
    tip = int(torch.argmax(v[:, 1]))
    assert min(other[tip, 0], pose[tip, 0]) < fwd[tip, 0] < max(other[tip, 0], pose[tip, 0])


def test_multi_component_e3_e4_and_unrelated_component_warns():
    v1, f1 = tube()
    # touching neighbour beside the bending plane (bending about z keeps its length): related by E3 only
    v2, f2 = tube(offset=(0.0, 0.0, 0.65))
    v3, f3 = tube(offset=(10.0, 0.0, 0.0))      # far away: nothing relates it
    tv = torch.cat([v1, v2, v3])
    tf = torch.cat([f1, f2 + v1.shape[0], f3 + 2 * v1.shape[0]])
    n1 = f1.shape[0]
    idx = torch.arange(n1)
    corr = Correspondence(pairs=torch.stack([idx, idx], 1), deformed_source=v1.float(),
                          orphans=torch.arange(n1, tf.shape[0]), unmatched_source=torch.zeros(0, dtype=torch.long),
                          fit_distance=0.0, scale=1.0, n_source_triangles=n1, n_target_triangles=tf.shape[0])
    with pytest.warns(RetargetWarning) as record:
        dt = DeformationTransfer(v1, f1, tv, tf, corr, TransferWeights(w5=0.0), proximity=0.03)
    text = " ".join(str(w.message) for w in record)
    assert "E3" in text and "related to nothing" in text
    assert dt.stats["e3_pairs"] > 0 and dt.stats["laplacian_vertices"] == 2 * v1.shape[0]
    shift = torch.tensor([0.3, 0.2, -0.1], dtype=torch.float64)
    pose = v1 + shift
    out = dt.solve_frame(pose).double()
    nv = v1.shape[0]
    np.testing.assert_allclose(out[:nv].numpy(), pose.numpy(), atol=1e-6)  # the matched tube is exact
    # a translated source: both unmatched tubes translate with it, keeping their shape
    np.testing.assert_allclose(out[nv:2 * nv].numpy(), (v2 + shift).numpy(), atol=1e-5)
    np.testing.assert_allclose(out[2 * nv:].numpy(), (v3 + shift).numpy(), atol=1e-5)
    # a bent source: the neighbour keeps its proportions and stays near the bent tube
    bent = bend(v1, 1.0)
    out = dt.solve_frame(bent).double()
    dist = edge_length_distortion(tv, out[None], tf)
    assert dist[1]["median"] < 0.05 and dist[2]["max"] < 1e-6
    gap = torch.cdist(out[nv:2 * nv], out[:nv]).min(dim=1).values
    assert float(gap.min()) < 0.2


def test_edge_length_distortion_per_component_and_over_the_mesh():
    # two separate triangles, the second scaled by 1.5: its edges stretch by 0.5, the first's by 0
    v = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 0, 0], [6, 0, 0], [5, 1, 0]], dtype=torch.float64)
    f = torch.tensor([[0, 1, 2], [3, 4, 5]])
    pose = v.clone()
    pose[3:] = v[3] + 1.5 * (v[3:] - v[3])
    per = edge_length_distortion(v, pose[None], f)
    assert per[0] == {"median": 0.0, "p95": 0.0, "max": 0.0}
    assert per[1]["median"] == pytest.approx(0.5) and per[1]["max"] == pytest.approx(0.5)
    whole = edge_length_distortion(v, pose[None], f, per_component=False)
    dev = np.array([0.0, 0.0, 0.0, 0.5, 0.5, 0.5])
    assert whole == pytest.approx({"median": float(np.median(dev)), "p95": float(np.percentile(dev, 95)),
                                   "max": 0.5})


def test_bad_input():
    v, f = tube()
    corr = identity_correspondence(v, f)
    with pytest.raises(InputError, match="w3"):
        DeformationTransfer(v, f, v, f, corr, TransferWeights(w3=-1.0))
    with pytest.raises(InputError, match="source_poses"):
        deformation_transfer(v, torch.zeros(2, 5, 3), f, v, f, correspondence=corr, progress=False)
    with pytest.raises(InputError, match="markers"):
        deformation_transfer(v, v[None], f, v, f, progress=False)
    with pytest.raises(InputError, match="target vertex 9999"):
        deformation_transfer(v, v[None], f, v, f, markers=[[0, 1], [5, 9999], [7, 7]], progress=False)
    with pytest.raises(InputError, match="at least 3"):
        deformation_transfer(v, v[None], f, v, f, markers=[[0, 1], [5, 6]], progress=False)
    bad_f = torch.cat([f, torch.tensor([[0, 0, 1]])])
    bad_corr = identity_correspondence(v, f)
    bad_corr.n_target_triangles = bad_f.shape[0]
    with pytest.warns(RetargetWarning, match="target_faces: 1 degenerate triangles.*left out"):
        dt = DeformationTransfer(v, f, v, bad_f, bad_corr, TransferWeights(w5=0.0))
    np.testing.assert_allclose(dt.solve_frame(bend(v, 0.5)).numpy(), bend(v, 0.5).numpy(), atol=1e-6)
    other = identity_correspondence(*tube(n_ring=6))
    with pytest.raises(InputError, match="correspondence"):
        DeformationTransfer(v, f, v, f, other)
    with pytest.raises(InputError, match="alpha"):
        DeformationTransfer(v, f, v, f, corr).solve_frame(v, alpha=2.0)


def test_weld_seams_move_together():
    v, f = tube()
    # split the tube along one seam: duplicate ring column 0 and re-point half the faces at the copies
    n_ring = 10
    seam = torch.arange(0, v.shape[0], n_ring)
    dup = v[seam]
    copy_of = {int(s): v.shape[0] + i for i, s in enumerate(seam)}
    tv = torch.cat([v, dup])
    tf = f.clone()
    for t in range(tf.shape[0]):
        if any(int(x) % n_ring == n_ring - 1 for x in f[t]):
            tf[t] = torch.tensor([copy_of.get(int(x), int(x)) for x in f[t]])
    corr = identity_correspondence(v, f)
    corr.deformed_source = v.float()
    corr.n_target_triangles = tf.shape[0]
    dt = DeformationTransfer(v, f, tv, tf, corr, TransferWeights(w5=0.0))
    assert dt.stats["welded_vertices"] == len(seam) and dt.stats["target_components"] == 1
    out = dt.solve_frame(bend(v, 0.7)).double()
    np.testing.assert_allclose(out[v.shape[0]:].numpy(), out[seam].numpy(), atol=1e-12)
    np.testing.assert_allclose(out[:v.shape[0]].numpy(), bend(v, 0.7).numpy(), atol=1e-6)


# ---------------------------------------------------------------------------------- real data
@pytest.fixture(scope="module")
def horse_camel():
    from conftest import SHARED_DATA
    from torchretarget.io.mesh import load_mesh, load_mesh_sequence
    d = SHARED_DATA / "meshes" / "sumner"
    if not d.is_dir():
        pytest.skip(f"real data folder {d} is absent")
    sv, sf = load_mesh(d / "horse_ref.obj")
    poses, _ = load_mesh_sequence([d / f"horse-{i:02d}.obj" for i in (1, 4, 7, 10)])
    tv, tf = load_mesh(d / "camel_ref.obj")
    markers = load_markers(d / "horse_camel.cons")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RetargetWarning)  # the camel has a few non-manifold edges
        corr = correspond(sv, sf, tv, tf, markers, progress=False)
    return sv, sf, poses, tv, tf, markers, corr


def _marker_angles(src_poses, tgt_poses, tgt_ref, markers):
    """Mean angle between the source's and the target's vectors joining nearby markers."""
    s, t = markers[:, 0], markers[:, 1]
    d = torch.cdist(src_poses[0, s].double(), src_poses[0, s].double())
    nn = d.topk(4, largest=False).indices[:, 1:]
    i = torch.arange(len(s))[:, None].expand_as(nn).reshape(-1)
    j = nn.reshape(-1)

    def vec(x, idx):
        return torch.nn.functional.normalize((x[:, idx[j]] - x[:, idx[i]]).double(), dim=-1)

    vs, vt = vec(src_poses, s), vec(tgt_poses, t)
    vt0 = vec(tgt_ref[None].expand(len(tgt_poses), -1, -1), t)
    ang = lambda a, b: float(torch.arccos((a * b).sum(-1).clamp(-1, 1)).mean())  # noqa: E731
    return ang(vs, vt), ang(vs, vt0)


@pytest.mark.slow
def test_horse_onto_camel(horse_camel):
    sv, sf, poses, tv, tf, markers, corr = horse_camel
    dt = DeformationTransfer(sv, sf, tv, tf, corr, TransferWeights(w5=0.0))
    out = dt.transfer(poses, progress=False)
    assert out.shape == (4, tv.shape[0], 3) and bool(torch.isfinite(out).all())
    # proportions: the camel's edges stretch no more than the horse's own poses stretch the horse's
    dist, src = edge_length_distortion(tv, out, tf)[0], edge_length_distortion(sv, poses, sf)[0]
    assert dist["median"] < 0.05
    assert dist["p95"] < src["p95"] + 0.1
    # the camel follows the horse: local marker directions match the horse's much better than rest
    follow, rest = _marker_angles(poses, out, tv, markers)
    assert follow < 0.6 * rest
    # the same with the default temporal term: still following, proportions a little looser
    out5 = DeformationTransfer(sv, sf, tv, tf, corr).transfer(poses, progress=False)
    assert edge_length_distortion(tv, out5, tf)[0]["median"] < 0.1
    assert _marker_angles(poses, out5, tv, markers)[0] < 0.7 * rest


@pytest.mark.slow
def test_cat_onto_lion(shared_data):
    from torchretarget.io.mesh import load_mesh, load_mesh_sequence
    d = shared_data / "meshes" / "sumner"
    sv, sf = load_mesh(d / "cat-poses" / "cat-reference.obj")
    poses, _ = load_mesh_sequence([d / "cat-poses" / f"cat-0{i}.obj" for i in (1, 5, 9)])
    tv, tf = load_mesh(d / "lion-poses" / "lion-reference.obj")
    markers = load_markers(d / "markers-cat-lion.yml")
    out = deformation_transfer(sv, poses, sf, tv, tf, markers, w5=0.0, progress=False)
    assert out.shape == (3, 5000, 3)
    dist, src = edge_length_distortion(tv, out, tf)[0], edge_length_distortion(sv, poses, sf)[0]
    assert dist["median"] < 0.05 and dist["p95"] < src["p95"] + 0.1
    follow, rest = _marker_angles(poses, out, tv, markers)
    assert follow < 0.6 * rest
