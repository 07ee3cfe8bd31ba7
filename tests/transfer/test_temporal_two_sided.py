"""Issue 13: E5 without lag (two-sided), pose sets left unblended, Sumner's published lion poses."""
from __future__ import annotations

import json
import math
import pathlib

import numpy as np
import pytest
import torch

from torchretarget.transfer import DeformationTransfer, TransferWeights, deformation_transfer, identity_correspondence
from torchretarget.transfer.deformation_transfer import temporal_weight

from test_deformation_transfer import bend, size, tube

ROOT = pathlib.Path(__file__).resolve().parents[2]


def best_shift(a: np.ndarray, b: np.ndarray, max_shift: int = 3) -> int:
    """The time shift s minimising the mean distance between a[f] and b[f + s] (over the common frames)."""
    cost = {}
    n = a.shape[0]
    for s in range(-max_shift, max_shift + 1):
        lo, hi = max(0, -s), min(n, n - s)
        cost[s] = float(np.linalg.norm(a[lo:hi] - b[lo + s:hi + s], axis=-1).mean())
    return min(cost, key=cost.get)


def _clip(v, n=24, amp=1.0):
    return torch.stack([bend(v, amp * math.sin(2 * math.pi * f / n) + 1e-3) for f in range(n)])


def test_two_sided_e5_does_not_lag():
    v, f = tube()
    clip = _clip(v)
    dt = DeformationTransfer(v, f, v, f, identity_correspondence(v, f), TransferWeights(w5=2.0))
    plain = DeformationTransfer(v, f, v, f, identity_correspondence(v, f), TransferWeights(w5=0.0))
    raw = plain.transfer(clip, progress=False).double().numpy()
    one = dt.transfer(clip, progress=False, two_sided=False).double().numpy()
    both = dt.transfer(clip, progress=False).double().numpy()
    assert best_shift(raw, one) >= 1  # the thesis's one-sided E5: the smoothed clip trails (2 frames here)
    assert best_shift(raw, both) == 0
    # still a smoothing: the second difference drops against the unsmoothed clip
    acc = lambda x: float(np.linalg.norm(x[2:] - 2 * x[1:-1] + x[:-2], axis=-1).mean())  # noqa: E731
    assert acc(both) < 0.9 * acc(raw)
    # and a symmetric one: the clip reversed in time gives the same frames reversed
    rev = dt.transfer(clip.flip(0), progress=False).double().numpy()[::-1]
    np.testing.assert_allclose(rev, both, atol=1e-5 * size(v))


def test_pose_set_identity_with_defaults():
    v, f = tube()
    poses = torch.stack([bend(v, a) for a in (0.9, -0.5, 1.4, 0.2)])  # unrelated poses, not a clip
    diag = size(v)
    out = deformation_transfer(v, poses, f, v, f, correspondence=identity_correspondence(v, f), progress=False)
    assert float((out.double() - poses).norm(dim=-1).max()) / diag < 1e-4
    # as an animation the same poses are blended by E5: the test above could fail
    blended = deformation_transfer(v, poses, f, v, f, correspondence=identity_correspondence(v, f), sequence=True,
                                   progress=False)
    assert float((blended.double() - poses).norm(dim=-1).max()) / diag > 1e-2
    assert temporal_weight(None, False) == 0.0 and temporal_weight(None, True) == 1.0
    assert temporal_weight(0.5, False) == 0.5


@pytest.mark.slow
def test_cat_lion_as_shipped_matches_the_published_lion_poses(shared_data, tmp_path):
    from torchretarget.cli import main
    from torchretarget.io.mesh import load_mesh
    out = tmp_path / "cat_lion"
    code = main(["run", str(ROOT / "configs" / "deformation_transfer_cat_lion.yaml"), "--out", str(out),
                 "--set", "output.gif=false", "--set", "output.poses=false", "--set", "run.progress=false"])
    assert code == 0
    desired = np.load(out / "transfer.npz")["desired"].astype(np.float64)
    names = json.loads((out / "metrics.json").read_text())["source_files"]
    d = shared_data / "meshes" / "sumner" / "lion-poses"
    ref, _ = load_mesh(d / "lion-reference.obj")
    diag = float((ref.max(0).values - ref.min(0).values).norm())
    assert len(names) == 9
    errors = []
    for name, mine in zip(names, desired):
        published, _ = load_mesh(d / name.replace("cat", "lion"))
        p = published.double().numpy()
        errors.append(float(np.linalg.norm((mine - mine.mean(0)) - (p - p.mean(0)), axis=1).mean()) / diag)
    assert max(errors) < 0.015, [f"{e:.4f}" for e in errors]
