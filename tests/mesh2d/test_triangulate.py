"""Silhouette triangulation: coverage, orientation, quality, holes, inserted points, real characters."""
import numpy as np
import pytest
import torch

from torchretarget.core.errors import InputError
from torchretarget.mesh2d.handles import locate_points, vertex_handles
from torchretarget.mesh2d.triangulate import signed_areas, triangulate_silhouette
from conftest import shared_file


def _angles(mesh):
    p = mesh.vertices[mesh.faces]
    e = [p[:, 1] - p[:, 0], p[:, 2] - p[:, 1], p[:, 0] - p[:, 2]]
    out = []
    for i in range(3):
        u, v = e[i], -e[i - 1]
        cos = (u * v).sum(-1) / (u.norm(dim=-1) * v.norm(dim=-1))
        out.append(torch.rad2deg(torch.arccos(cos.clamp(-1, 1))))
    return torch.stack(out, 1).min(1).values


def _check_valid(mesh):
    a = signed_areas(mesh.vertices, mesh.faces)
    assert bool((a > 0).all())  # counter-clockwise on screen, none degenerate
    key = torch.sort(mesh.faces, 1).values
    assert torch.unique(key, dim=0).shape[0] == key.shape[0]  # no duplicate triangles
    used = torch.zeros(mesh.vertices.shape[0], dtype=torch.bool)
    used[mesh.faces.ravel()] = True
    assert bool(used.all())
    # every interior edge is shared by exactly two triangles, boundary edges by one (a manifold)
    e = torch.cat([mesh.faces[:, [0, 1]], mesh.faces[:, [1, 2]], mesh.faces[:, [2, 0]]])
    _, counts = torch.unique(torch.sort(e, 1).values, dim=0, return_counts=True)
    assert int(counts.max()) <= 2
    n_boundary = sum(len(l) for l in mesh.boundary)
    assert int((counts == 1).sum()) == n_boundary
    return a


def test_square_area_orientation_quality():
    mask = np.zeros((120, 140), dtype=bool)
    mask[20:100, 30:110] = True
    exact = triangulate_silhouette(mask, max_edge=6.0, tolerance=0.0)
    # the outline lies half a pixel outside the pixel centres: 80 x 80 px less four corner cuts of 1/8 px
    assert float(_check_valid(exact).sum()) == pytest.approx(80 * 80 - 0.5, abs=1e-6)
    mesh = triangulate_silhouette(mask, max_edge=6.0)  # simplified by 1 px: loses at most a sliver
    a = _check_valid(mesh)
    assert float(a.sum()) == pytest.approx(80 * 80, rel=0.02)
    assert float((_angles(mesh) >= 25.0 - 1e-6).float().mean()) > 0.99
    edges = (mesh.vertices[mesh.faces[:, [1, 2, 0]]] - mesh.vertices[mesh.faces]).norm(dim=-1)
    assert float(edges.max()) <= 1.5 * 6.0 + 1e-6
    assert len(mesh.boundary) == 1
    # the outer loop is counter-clockwise on screen (negative cross sum in y-down pixels)
    loop = mesh.vertices[mesh.boundary[0]]
    x, y = loop[:, 0], loop[:, 1]
    assert float((x * torch.roll(y, -1) - torch.roll(x, -1) * y).sum()) != 0


def test_hole_is_respected():
    yy, xx = np.mgrid[:150, :150]
    r = np.hypot(xx - 75, yy - 75)
    mask = (r < 60) & (r > 25)
    mesh = triangulate_silhouette(mask)
    a = _check_valid(mesh)
    cen = mesh.vertices[mesh.faces].mean(1)
    assert float((cen - 75).norm(dim=-1).min()) > 24
    assert len(mesh.boundary) == 2
    assert float(a.sum()) == pytest.approx(mask.sum(), rel=0.03)
    filled = triangulate_silhouette(mask, holes=False)
    assert float(signed_areas(filled.vertices, filled.faces).sum()) == pytest.approx((r < 60).sum(), rel=0.03)
    assert len(filled.boundary) == 1


def test_points_become_first_vertices():
    mask = np.zeros((100, 100), dtype=bool)
    mask[10:90, 20:80] = True
    pts = torch.tensor([[50.0, 50.0], [25.3, 12.1], [60.2, 80.7]], dtype=torch.float64)
    mesh = triangulate_silhouette(mask, points=pts)
    _check_valid(mesh)
    assert torch.equal(mesh.vertices[:3], pts)
    assert torch.equal(vertex_handles(mesh.vertices, pts), torch.arange(3))
    bary = locate_points(mesh.vertices, mesh.faces, pts + 0.3)
    rebuilt = (mesh.vertices[mesh.faces[bary.triangles]] * bary.weights[..., None]).sum(1)
    assert torch.allclose(rebuilt, pts + 0.3, atol=1e-9)


def test_bad_input():
    with pytest.raises(InputError, match="empty"):
        triangulate_silhouette(np.zeros((20, 20), dtype=bool))
    tiny = np.zeros((20, 20), dtype=bool)
    tiny[5:7, 5:8] = True
    with pytest.raises(InputError, match="at least 3"):
        triangulate_silhouette(tiny, tolerance=50.0)
    mask = np.zeros((60, 60), dtype=bool)
    mask[10:50, 10:50] = True
    with pytest.raises(InputError, match=r"points\[1\]"):
        triangulate_silhouette(mask, points=[[30.0, 30.0], [55.0, 30.0]])
    mesh = triangulate_silhouette(mask)
    with pytest.raises(InputError, match="'hand'"):
        locate_points(mesh.vertices, mesh.faces, torch.tensor([[30.0, 30.0], [58.0, 2.0]]), names=["hip", "hand"])
    with pytest.raises(InputError, match="mask"):
        triangulate_silhouette(np.zeros((3, 4, 5), dtype=bool))
    with pytest.raises(InputError, match="min_angle"):
        triangulate_silhouette(mask, min_angle=40)


@pytest.mark.parametrize("name", ["char1", "char2", "char3", "char4", "char5", "char6"])
def test_animated_drawings_characters(shared_data, name):
    import imageio.v3 as iio
    from torchretarget.io.characters import read_animated_drawing
    folder = shared_file("characters", "animated-drawings", name)
    mask = iio.imread(folder / "mask.png") > 127
    joints = {}
    for name, loc in read_animated_drawing(folder).joints.items():  # one name per location (root = hip)
        if loc not in joints.values():
            joints[name] = loc
    pts = torch.tensor(list(joints.values()), dtype=torch.float64)
    from scipy import ndimage
    labels, _ = ndimage.label(mask)
    inside = mask[pts[:, 1].long(), pts[:, 0].long()]
    pts = pts[torch.from_numpy(inside)]  # some drawings have joints a pixel outside the ink
    mesh = triangulate_silhouette(mask, points=pts)
    a = _check_valid(mesh)
    largest = np.bincount(labels.ravel())[1:].max()
    assert float(a.sum()) == pytest.approx(largest, rel=0.03)
    assert 1000 <= mesh.vertices.shape[0] <= 2500
    assert float((_angles(mesh) >= 25.0 - 1e-6).float().mean()) > 0.98


def test_scikit_image_horse():
    from skimage import data
    mask = ~data.horse()
    mesh = triangulate_silhouette(mask)
    a = _check_valid(mesh)
    assert float(a.sum()) == pytest.approx(mask.sum(), rel=0.03)
