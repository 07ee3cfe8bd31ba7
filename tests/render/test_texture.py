"""Texture-mapped rendering: identity, shifts, a naive rasteriser, anti-aliased coverage, overlays."""
import pytest
import torch

from torchretarget.core.errors import InputError
from torchretarget.mesh2d.triangulate import triangulate_silhouette
from torchretarget.render.mesh_overlay import draw_mesh_overlay
from torchretarget.render.texture import TextureRenderer, rasterize, render_textured


def _texture(H=64, W=80):
    yy, xx = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij")
    r = 0.5 + 0.5 * torch.sin(xx / 5)
    g = 0.5 + 0.5 * torch.cos(yy / 7)
    b = (xx + yy) / (H + W)
    mask = torch.zeros(H, W, dtype=torch.bool)
    mask[8:56, 10:70] = True
    return torch.stack([r, g, b, mask.float()]), mask


def test_identity_render_reproduces_texture():
    tex, mask = _texture()
    mesh = triangulate_silhouette(mask.numpy(), max_edge=6.0, tolerance=0.0)
    inner = torch.zeros_like(mask)
    inner[10:54, 12:68] = True
    exact = render_textured(tex, mesh.vertices, mesh.faces, mesh.vertices, supersample=1)
    assert float((exact[:, inner] - tex[:3, inner]).abs().max()) < 1e-4
    out = render_textured(tex, mesh.vertices, mesh.faces, mesh.vertices, supersample=2, antialias="full")
    assert out.shape == (3, 64, 80)
    # 2x2 sub-pixels at +-1/4 px, each sampled bilinearly, averaged: the box-filtered texture
    yy, xx = torch.meshgrid(torch.arange(64.0), torch.arange(80.0), indexing="ij")
    ref = 0
    for ox in (-0.25, 0.25):
        for oy in (-0.25, 0.25):
            grid = torch.stack([2 * (xx + ox) / 79 - 1, 2 * (yy + oy) / 63 - 1], -1)[None]
            ref = ref + torch.nn.functional.grid_sample(tex[None, :3], grid, align_corners=True)[0] / 4
    assert float((out[:, inner] - ref[:, inner]).abs().max()) < 1e-4
    assert torch.allclose(out[:, ~mask], torch.ones(3, int((~mask).sum())))  # white background


def test_edge_antialiasing_matches_full_supersampling_coverage():
    tex, mask = _texture()
    mesh = triangulate_silhouette(mask.numpy(), max_edge=6.0)
    th = torch.tensor(0.3, dtype=torch.float64)
    R = torch.stack([torch.stack([th.cos(), -th.sin()]), torch.stack([th.sin(), th.cos()])])
    v = ((mesh.vertices - 40) @ R.T + 40.3)[None]
    v = torch.cat([v, v * 0.9 + torch.tensor([3.7, 2.2], dtype=torch.float64)])
    rgb = tex[:3]  # opaque texture: alpha is the coverage alone
    for s in (2, 3):
        edges = render_textured(rgb, mesh.vertices, mesh.faces, v, background=None, supersample=s)
        full = render_textured(rgb, mesh.vertices, mesh.faces, v, background=None, supersample=s, antialias="full")
        hard = render_textured(rgb, mesh.vertices, mesh.faces, v, background=None, supersample=1)
        assert torch.allclose(edges[:, 3], full[:, 3], atol=1e-6)  # identical coverage everywhere
        frac = (edges[:, 3] > 0) & (edges[:, 3] < 1)
        assert int(frac.sum()) > 100  # the silhouette edge is anti-aliased
        # pixels whose neighbours are all covered are farther than a pixel from the outline
        inside = -torch.nn.functional.max_pool2d(-edges[:, 3:], 3, 1, 1)[:, 0] == 1
        assert torch.allclose(edges[:, :3].permute(0, 2, 3, 1)[inside], hard[:, :3].permute(0, 2, 3, 1)[inside],
                              atol=1e-6)  # colour at pixel centres inside


def test_integer_shift_shifts_image_and_batch_matches():
    tex, mask = _texture()
    mesh = triangulate_silhouette(mask.numpy(), max_edge=6.0, tolerance=0.0)
    v = mesh.vertices[None] + torch.tensor([[[0.0, 0.0]], [[5.0, -3.0]]], dtype=torch.float64)
    out = render_textured(tex, mesh.vertices, mesh.faces, v, background=(0.0, 0.0, 0.0), supersample=2)
    assert out.shape == (2, 3, 64, 80)
    assert torch.allclose(out[1, :, :-3, 5:], out[0, :, 3:, :-5], atol=1e-5)  # x + 5, y - 3
    single = render_textured(tex, mesh.vertices, mesh.faces, v[1], background=(0.0, 0.0, 0.0), supersample=2)
    assert torch.allclose(single, out[1], atol=1e-6)


def test_rasterize_matches_naive_loop():
    torch.manual_seed(0)
    v = torch.tensor([[[1.2, 1.7], [14.3, 2.1], [6.6, 12.9], [17.5, 15.2], [0.4, 18.8]]])
    f = torch.tensor([[0, 2, 1], [1, 2, 3], [2, 4, 3]])
    idx, tri, w = rasterize(v, f, (20, 20))
    got = {int(i): (int(t), w[k]) for k, (i, t) in enumerate(zip(idx, tri))}
    for y in range(20):
        for x in range(20):
            hit = None
            for t, (a, b, c) in enumerate(f.tolist()):
                A, B, C = v[0, a], v[0, b], v[0, c]
                M = torch.stack([B - A, C - A], 1)
                l = torch.linalg.solve(M, torch.tensor([x, y], dtype=torch.float32) - A)
                if l.min() > 1e-3 and l.sum() < 1 - 1e-3:
                    hit = (t, torch.stack([1 - l.sum(), l[0], l[1]]))
            if hit is not None:
                assert y * 20 + x in got
                t, bw = got[y * 20 + x]
                assert t == hit[0]
                assert torch.allclose(bw, hit[1], atol=1e-5)
                rebuilt = (v[0, f[t]] * bw[:, None]).sum(0)
                assert torch.allclose(rebuilt, torch.tensor([x, y], dtype=torch.float32), atol=1e-4)
    assert len(got) == len(set(got))  # each pixel once


def test_antialiased_edge_has_fractional_coverage():
    tex = torch.ones(4, 20, 20)
    v = torch.tensor([[2.0, 2.0], [10.0, 2.0], [10.0, 14.0], [2.0, 14.0]], dtype=torch.float64)
    f = torch.tensor([[0, 3, 2], [0, 2, 1]])
    out = render_textured(tex, v, f, v, background=None, supersample=2)  # RGBA
    alpha = out[3]
    # the edge x = 10 passes through the centres of column 10: half covered; column 6 fully
    assert float(alpha[8, 10]) == pytest.approx(0.5, abs=1e-6)
    assert float(alpha[8, 6]) == pytest.approx(1.0, abs=1e-6)
    assert float(alpha[8, 12]) == 0.0
    hard = render_textured(tex, v, f, v, background=None, supersample=1)[3]
    assert set(torch.unique(hard).tolist()) <= {0.0, 1.0}
    assert float(render_textured(tex, v, f, v, background=None, supersample=4)[3][8, 10]) == pytest.approx(0.5)
    three = render_textured(tex, v, f, v, background=None, supersample=3)[3]  # odd factor: middle sample on the edge
    assert float(three[8, 6]) == pytest.approx(1.0) and float(three[8, 12]) == 0.0
    assert float(three[8, 10]) == pytest.approx(2 / 3, abs=1e-6)


def test_background_image_and_bad_input():
    tex, mask = _texture()
    mesh = triangulate_silhouette(mask.numpy(), max_edge=8.0)
    bg = torch.rand(3, 64, 80)
    out = render_textured(tex, mesh.vertices, mesh.faces, mesh.vertices, background=bg)
    assert torch.allclose(out[:, 0, 0], bg[:, 0, 0])
    with pytest.raises(InputError, match="texture"):
        render_textured(tex[:2], mesh.vertices, mesh.faces, mesh.vertices)
    with pytest.raises(InputError, match="supersample"):
        render_textured(tex, mesh.vertices, mesh.faces, mesh.vertices, supersample=0)
    with pytest.raises(InputError, match="vertices"):
        render_textured(tex, mesh.vertices, mesh.faces, mesh.vertices[:-1])
    with pytest.raises(InputError, match="background"):
        render_textured(tex, mesh.vertices, mesh.faces, mesh.vertices, background=(1.0, 0.0))


def test_overlay_draws_edges_and_handles():
    tex, mask = _texture()
    mesh = triangulate_silhouette(mask.numpy(), max_edge=8.0)
    frame = torch.ones(1, 3, 64, 80)
    hp = mesh.vertices[None, :2]
    out = draw_mesh_overlay(frame, mesh.vertices[None], mesh.faces, hp)
    x, y = (int(round(c)) for c in hp[0, 0].tolist())
    assert torch.allclose(out[0, :, y, x], torch.tensor([0.9, 0.1, 0.1]))
    changed = (out != frame).any(1)[0]
    assert int(changed.sum()) > 200 and not bool(changed[0:4, 0:4].any())  # edges drawn, far corner clean


@pytest.mark.parametrize("antialias", ["edges", "full"])
def test_overlapping_parts_follow_the_depth_order(antialias):
    """Two squares of one texture (left half red, right half blue) moved onto each other: where they overlap,
    the square with the higher priority is drawn, whatever the triangle order; without priority the lower
    index wins, and no pixel is counted twice."""
    tex = torch.zeros(4, 20, 40)
    tex[0, :, :20] = 1.0
    tex[2, :, 20:] = 1.0
    tex[3] = 1.0
    sq = lambda x0: torch.tensor([[x0, 2.0], [x0 + 15, 2.0], [x0 + 15, 17.0], [x0, 17.0]], dtype=torch.float64)
    rest = torch.cat([sq(2.0), sq(22.0)])
    faces = torch.tensor([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    moved = torch.cat([sq(2.0), sq(8.0)])  # the blue square now covers x in [8, 17] of the red one
    blue_on_top = render_textured(tex, rest, faces, moved, size=(20, 40), background=None, supersample=2,
                                  antialias=antialias, priority=torch.tensor([0.0, 0.0, 1.0, 1.0]))
    red_on_top = render_textured(tex, rest, faces, moved, size=(20, 40), background=None, supersample=2,
                                 antialias=antialias, priority=torch.tensor([1.0, 1.0, 0.0, 0.0]))
    by_index = render_textured(tex, rest, faces, moved, size=(20, 40), background=None, supersample=2,
                               antialias=antialias)
    y, x = 10, 12  # inside both squares
    assert blue_on_top[2, y, x] == pytest.approx(1.0) and blue_on_top[0, y, x] == pytest.approx(0.0)
    assert red_on_top[0, y, x] == pytest.approx(1.0) and red_on_top[2, y, x] == pytest.approx(0.0)
    assert torch.equal(by_index, red_on_top)  # the red square has the lower triangle indices
    for img in (blue_on_top, red_on_top, by_index):
        assert float(img[3].max()) <= 1.0 + 1e-6  # coverage never summed over the two layers
        assert img[3, y, x] == pytest.approx(1.0)
    with pytest.raises(InputError, match="priority"):
        render_textured(tex, rest, faces, moved, priority=torch.zeros(3))


def _overlapping_scene():
    """The test texture's mesh, its right half swung over its left half (parts overlap, some triangles
    shrink to slivers), in three frames, with a depth order."""
    tex, mask = _texture()
    mesh = triangulate_silhouette(mask.numpy(), max_edge=5.0, tolerance=0.0)
    v = mesh.vertices.to(torch.float64)
    frames = []
    for k, angle in enumerate((0.3, 1.9, 3.0)):
        c, s = torch.cos(torch.tensor(angle, dtype=torch.float64)), torch.sin(torch.tensor(angle, dtype=torch.float64))
        right = v[:, 0] > 40
        rot = (v - torch.tensor([40.0, 32.0], dtype=torch.float64)) @ torch.stack([torch.stack([c, s]), torch.stack([-s, c])])
        moved = torch.where(right[:, None], rot + torch.tensor([40.0, 32.0], dtype=torch.float64), v)
        frames.append(moved + 0.37 * k + 0.05 * torch.randn_like(v))
    centroids = v[mesh.faces].mean(1)
    priority = (centroids[:, 0] > 40).to(torch.float64) + 0.5 * (centroids[:, 1] > 32)
    return tex, mesh, torch.stack(frames), priority


@pytest.mark.parametrize("supersample,antialias", [(1, "edges"), (2, "edges"), (3, "edges"), (2, "full")])
def test_compiled_path_matches_the_torch_path_bit_for_bit(supersample, antialias):
    """The numba kernels reproduce the torch path's float32 arithmetic (stencils, barycentric tests, the
    bilinear sample, the sub-pixels' summation order, the compositing): every output value is equal."""
    from torchretarget.render import kernels
    if not kernels.available():
        pytest.skip("numba is not importable")
    tex, mesh, frames, priority = _overlapping_scene()
    for background in (None, (0.2, 0.5, 0.9), torch.rand(3, 70, 90)):
        for prio in (priority, None):
            kw = dict(size=(70, 90), background=background, supersample=supersample, antialias=antialias,
                      priority=prio)
            ref = render_textured(tex, mesh.vertices, mesh.faces, frames, backend="torch", **kw)
            out = render_textured(tex, mesh.vertices, mesh.faces, frames, backend="numba", **kw)
            assert out.shape == ref.shape and out.dtype == ref.dtype
            assert torch.equal(out, ref), float((out - ref).abs().max())
            assert float((ref[:, :3] - ref[:, :3].mean()).abs().max()) > 0.1  # a real picture, not a blank
    with pytest.raises(InputError, match="backend"):
        render_textured(tex, mesh.vertices, mesh.faces, frames, backend="cuda")


@pytest.mark.parametrize("backend", ["torch", "auto"])
def test_one_renderer_drawing_chunks_equals_one_call(backend):
    """Chunks of a clip drawn on one set-up (texture premultiplied, ranks, numpy views made once) are the
    same frames, bit for bit, as a render_textured call per chunk; the set-up is reused, not remade."""
    tex, mesh, frames, priority = _overlapping_scene()
    kw = dict(size=(70, 90), background=None)
    renderer = TextureRenderer(tex, mesh.vertices, mesh.faces, priority=priority, backend=backend)
    for chunk in (frames[:2], frames[2:], frames):
        ref = render_textured(tex, mesh.vertices, mesh.faces, chunk, priority=priority, backend=backend, **kw)
        assert torch.equal(renderer.render(chunk, **kw), ref)
    ref = render_textured(tex, mesh.vertices, mesh.faces, frames[1], priority=priority, backend=backend, **kw)
    assert torch.equal(renderer.render(frames[1], **kw), ref)  # unbatched
    premul = renderer.premul
    renderer.render(frames[:1], **kw)
    assert renderer.premul is premul
    with pytest.raises(InputError, match="vertices"):
        renderer.render(frames[:, :3], **kw)
    with pytest.raises(InputError, match="supersample"):
        TextureRenderer(tex, mesh.vertices, mesh.faces, supersample=0)


def test_compiled_bilinear_sample_is_grid_samples():
    """The kernels' texture sample against ``grid_sample`` itself at random points: bit-equal (torch's
    AVX2 kernels contract the corner sum into fused multiply-adds; the kernels find out which, once)."""
    import numpy as np
    from torchretarget.render import kernels
    if not kernels.available():
        pytest.skip("numba is not importable")
    premul = torch.rand(4, 37, 53)
    tab = torch.tensor([[0.0, 0.0, 52.0, 0.0, 0.0, 36.0]])
    w = torch.rand(20000, 2)
    w[:5] = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [0.5, 0.5]])  # corners: the border rows
    uv = tab[0, 0:2] + w[:, 0:1] * tab[0, 2:4] + w[:, 1:2] * tab[0, 4:6]
    grid = torch.stack([2 * uv[:, 0] / 52 - 1, 2 * uv[:, 1] / 36 - 1], -1)
    ref = torch.nn.functional.grid_sample(premul[None], grid.view(1, 1, -1, 2), mode="bilinear",
                                          padding_mode="border", align_corners=True)[0, :, 0].numpy()
    out = np.zeros((4, len(w)), dtype=np.float32)
    kernels._probe(premul.numpy(), tab.numpy(), w.numpy(), kernels.fused_sampling(), out)
    assert np.array_equal(out, ref)


@pytest.mark.slow
def test_compiled_path_matches_on_a_real_character(shared_data):
    """AnimatedDrawings' char1, its arms swung across its body by ARAP, layered by its skeleton, on a
    canvas larger than the drawing: the compiled frames equal the torch path's."""
    from torchretarget.config.cartoon_target import TargetSection
    from torchretarget.mesh2d.motion import skeleton_layers
    from torchretarget.pipelines.cartoon_retarget import load_target
    from torchretarget.render import kernels
    from torchretarget.warp.arap import ARAPDeformer
    if not kernels.available():
        pytest.skip("numba is not importable")
    tg = load_target(TargetSection(character=shared_data / "characters" / "animated-drawings" / "char1"))
    names = list(tg.joints)
    kp = torch.tensor([tg.joints[n] for n in names], dtype=torch.float64)
    par = [names.index(tg.parents[n]) if tg.parents.get(n) is not None else -1 for n in names]
    uniq, group = torch.unique(kp, dim=0, return_inverse=True)
    mesh = triangulate_silhouette(tg.mask, points=uniq)
    centre = kp.mean(0)
    paths = []
    for angle in (0.0, 1.2, 2.4):  # hands and elbows turn about the body's centre, across it
        c, s = torch.cos(torch.tensor(angle, dtype=torch.float64)), torch.sin(torch.tensor(angle, dtype=torch.float64))
        rot = (uniq - centre) @ torch.stack([torch.stack([c, s]), torch.stack([-s, c])]) + centre
        arm = torch.tensor([any(("hand" in n or "elbow" in n) and group[i] == u for i, n in enumerate(names))
                            for u in range(len(uniq))])
        paths.append(torch.where(arm[:, None], rot, uniq))
    verts = ARAPDeformer(mesh.vertices, mesh.faces, torch.arange(len(uniq)), iterations=0,
                         flip_rounds=0).solve(torch.stack(paths)) + 40.0
    priority = skeleton_layers(mesh.vertices, mesh.faces, kp, par)
    H, W = tg.mask.shape
    kw = dict(size=(H + 80, W + 80), background=None, priority=priority)
    ref = render_textured(tg.image, mesh.vertices, mesh.faces, verts, backend="torch", **kw)
    out = render_textured(tg.image, mesh.vertices, mesh.faces, verts, backend="numba", **kw)
    assert torch.equal(out, ref)
    assert float(ref[:, 3].sum()) > 0.5 * float(tg.mask.sum()) * 3  # the character is drawn in every frame


def test_gradients_take_the_torch_path():
    """The torch path differentiates in the vertices; backend 'auto' keeps it when gradients are needed."""
    tex, mesh, frames, _ = _overlapping_scene()
    v = frames[:1].clone().requires_grad_(True)
    out = render_textured(tex, mesh.vertices, mesh.faces, v, size=(70, 90), supersample=2)
    out.sum().backward()
    assert v.grad is not None and float(v.grad.abs().sum()) > 0
    with pytest.raises(InputError, match="gradients"):
        render_textured(tex, mesh.vertices, mesh.faces, v, size=(70, 90), backend="numba")


def test_renderer_backpropagates_to_its_texture_on_every_render():
    # the premultiplied texture's graph was made once and freed by the first backward: the second raised
    torch.manual_seed(0)
    tex = torch.rand(4, 16, 16, requires_grad=True)
    rest = torch.tensor([[1.0, 1.0], [14.0, 1.0], [1.0, 14.0], [14.0, 14.0]])
    f = torch.tensor([[0, 1, 2], [1, 3, 2]])
    r = TextureRenderer(tex, rest, f)
    grads = []
    for k in range(2):
        tex.grad = None
        r.render(rest + 0.3 * k).sum().backward()
        grads.append(tex.grad.clone())
    tex.grad = None
    TextureRenderer(tex, rest, f).render(rest + 0.3).sum().backward()  # a fresh renderer's gradient
    assert float(grads[0].abs().sum()) > 0 and torch.equal(grads[1], tex.grad)
    # without gradients the cached texture is used: the same frame as a detached texture's renderer
    with torch.no_grad():
        out = r.render(rest + 0.3)
    assert torch.equal(out, TextureRenderer(tex.detach(), rest, f).render(rest + 0.3))
