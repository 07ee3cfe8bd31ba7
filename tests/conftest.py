"""Shared fixtures: seeds, the shared real-data folder (skipped when absent), run folders."""
from __future__ import annotations

import os
import pathlib
import random

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch starts its threads (see torchretarget/__init__.py)

import numpy as np
import pytest
import torch

ROOT = pathlib.Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"


@pytest.fixture(autouse=True)
def _seed():
    random.seed(0)
    np.random.seed(0)
    torch.manual_seed(0)
    yield


@pytest.fixture
def shared_data() -> pathlib.Path:
    """``../shared/data`` beside the checkout; tests using it skip when it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data folder {SHARED_DATA} is absent")
    return SHARED_DATA


def shared_file(*parts) -> pathlib.Path:
    """A file under ``../shared/data``, skipping the calling test when it is absent."""
    p = SHARED_DATA.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"real data file {p} is absent")
    return p


def grid_mesh(n: int, size: float):
    """A square of ``n x n`` vertices and ``size`` pixels split into consistently oriented triangles:
    ``(vertices (n*n, 2) float64, faces (2 (n-1)^2, 3) int64)``."""
    xs = torch.linspace(0, size, n, dtype=torch.float64)
    gy, gx = torch.meshgrid(xs, xs, indexing="ij")
    faces = []
    for i in range(n - 1):
        for j in range(n - 1):
            a, b, c, d = i * n + j, i * n + j + 1, (i + 1) * n + j, (i + 1) * n + j + 1
            faces += [[a, c, b], [b, c, d]]
    return torch.stack([gx.ravel(), gy.ravel()], 1), torch.tensor(faces)


def character_on_harness(name, motion):
    """An AnimatedDrawings character's mesh (joints as handle vertices, coincident ones merged), 48 frames of
    the harness motion and its deformer, as scripts/eval_arap.py builds them."""
    import imageio.v3 as iio
    from torchretarget.io.characters import read_animated_drawing
    from torchretarget.mesh2d.triangulate import triangulate_silhouette
    from torchretarget.warp.arap import ARAPDeformer
    from torchretarget.synthetic.joint_motion import swing_skeleton
    ch = read_animated_drawing(shared_file("characters", "animated-drawings", name))
    mask = iio.imread(ch.mask)
    mask = (mask[..., :3].mean(-1) if mask.ndim == 3 else mask) > 127
    kp = torch.tensor(list(ch.joints.values()), dtype=torch.float64)
    uniq, group = torch.unique(kp, dim=0, return_inverse=True)
    mesh = triangulate_silhouette(mask, points=uniq)
    paths = swing_skeleton(ch.joints, ch.parents, n_frames=48, motion=motion, seed=0)
    q = torch.zeros(48, len(uniq), 2, dtype=torch.float64).index_add_(1, group, paths)
    q /= torch.bincount(group).to(torch.float64)[None, :, None]
    return mesh, q, ARAPDeformer(mesh.vertices, mesh.faces, torch.arange(len(uniq)))
