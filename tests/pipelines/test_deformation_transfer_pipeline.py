"""``task: deformation_transfer`` end to end, the CLI's errors, the example configs, the mesh renderer."""
from __future__ import annotations

import json
import math
import pathlib

import numpy as np
import pytest
import torch
import yaml

from torchretarget.cli import main
from torchretarget.config import load_config
from torchretarget.core.errors import InputError
from torchretarget.io.mesh import load_mesh, write_obj
from torchretarget.render.mesh3d import render_meshes, side_by_side, view_rotation

ROOT = pathlib.Path(__file__).resolve().parents[2]


def _tube(n_ring=8, n_len=10, length=2.0):
    a = np.arange(n_ring) * 2 * math.pi / n_ring
    y = np.linspace(0, length, n_len)
    v = np.stack([0.3 * np.cos(a)[None].repeat(n_len, 0), y[:, None].repeat(n_ring, 1),
                  0.3 * np.sin(a)[None].repeat(n_len, 0)], -1).reshape(-1, 3)
    f = []
    for i in range(n_len - 1):
        for j in range(n_ring):
            a0, a1 = i * n_ring + j, i * n_ring + (j + 1) % n_ring
            f += [[a0, a0 + n_ring, a1], [a1, a0 + n_ring, a1 + n_ring]]
    return v, np.array(f)


def _bend(v, angle, length=2.0):
    phi = angle * v[:, 1] / length
    r = length / angle
    out = v.copy()
    out[:, 0] = r * (1 - np.cos(phi)) + v[:, 0] * np.cos(phi)
    out[:, 1] = r * np.sin(phi) - v[:, 0] * np.sin(phi)
    return out


@pytest.fixture
def tube_case(tmp_path):
    """A thin tube bending over 4 poses, transferred onto a fatter, longer tube (inline markers)."""
    v, f = _tube()
    data = tmp_path / "data"
    write_obj(data / "src.obj", v, f)
    for i, ang in enumerate([0.2, 0.5, 0.8, 1.1]):
        write_obj(data / "poses" / f"p-{i + 1}.obj", _bend(v, ang), f)
    tv = v * np.array([1.5, 1.2, 1.5])
    write_obj(data / "tgt.obj", tv, f)
    n = len(v)
    cfg = {"task": "deformation_transfer", "name": "tube",
           "source": {"reference": "data/src.obj", "poses": "data/poses"},
           "target": {"reference": "data/tgt.obj"},
           "markers": {"pairs": [[0, 0], [n // 2, n // 2], [n - 1, n - 1], [n - 5, n - 5]]},
           "output": {"gif_size": 48}, "run": {"progress": False}}
    path = tmp_path / "tube.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return tmp_path, path, cfg, v, f, tv


def test_tube_run_writes_everything(tube_case):
    tmp, path, cfg, v, f, tv = tube_case
    out = tmp / "run"
    assert main(["run", str(path), "--out", str(out)]) == 0
    npz = np.load(out / "transfer.npz")
    assert npz["desired"].shape == (4, len(tv), 3) and np.array_equal(npz["faces"], f)
    objs = sorted((out / "poses").glob("*.obj"))
    assert len(objs) == 4
    pv, pf = load_mesh(objs[-1])
    np.testing.assert_allclose(pv.numpy(), npz["desired"][-1], atol=1e-5)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["frames"] == 4 and len(metrics["fit_residual_per_frame"]) == 4
    assert set(metrics["edge_length_distortion"]["target"]) == {"0"}
    assert metrics["jitter"]["target"] >= 0
    import imageio.v3 as iio
    gif = iio.imread(out / "side_by_side.gif")
    assert gif.shape[0] == 4 and gif.shape[1] == 48 and gif.shape[2] == 2 * 48 + 4
    # the fat tube bends like the thin one: its tip moves the same way
    tip = np.argmax(tv[:, 1])
    assert npz["desired"][-1, tip, 0] > npz["desired"][0, tip, 0] + 0.3
    assert (out / "run.json").is_file()


@pytest.mark.parametrize("change, words", [
    ({"markers": {"pairs": [[0, 0], [1, 1], [2, 9999]]}}, "target vertex 9999"),
    ({"markers": {"pairs": [[0, 0], [1, 1]]}}, "at least 3"),
    ({"markers": {"file": "nowhere.cons"}}, "nowhere.cons"),
    ({"source": {"reference": "data/src.obj", "poses": "data/none-*.obj"}}, "source.poses: no file matches"),
    ({"target": {"reference": "data/missing.obj"}}, "missing.obj"),
])
def test_cli_errors_exit_2_and_leave_no_folder(tube_case, capsys, change, words):
    tmp, path, cfg, *_ = tube_case
    cfg = {**cfg, **change}
    path.write_text(yaml.safe_dump(cfg))
    out = tmp / "runs" / "bad"
    assert main(["run", str(path), "--out", str(out)]) == 2
    assert words in capsys.readouterr().err
    assert not out.exists()
    assert not (tmp / "runs").exists() or not list((tmp / "runs").glob(".*partial*"))


def test_degenerate_target_warns_and_runs(tube_case):
    from torchretarget.core.errors import RetargetWarning
    tmp, path, cfg, v, f, tv = tube_case
    bad_f = np.vstack([f, [[0, 0, 1]]])
    write_obj(tmp / "data" / "tgt.obj", tv, bad_f)
    out = tmp / "degenerate"
    with pytest.warns(RetargetWarning, match="degenerate"):
        assert main(["run", str(path), "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert any("degenerate" in w for w in metrics["warnings"])
    assert np.isfinite(np.load(out / "transfer.npz")["desired"]).all()


def test_example_configs_load_and_point_at_the_data():
    paths = sorted((ROOT / "configs").glob("deformation_transfer_*.yaml"))
    assert len(paths) == 2
    for p in paths:
        cfg = load_config(p)
        assert cfg.task == "deformation_transfer"
        assert (cfg.weights.w1, cfg.weights.w2, cfg.weights.w3, cfg.weights.w4, cfg.weights.w5) == (1, 1, 2, 1, None)
        assert not cfg.source.sequence  # separate poses: E5 off by default
        assert str(cfg.source.reference).startswith(str(ROOT / "configs"))


@pytest.mark.slow
def test_cat_lion_config_small(shared_data, tmp_path):
    out = tmp_path / "cat"
    code = main(["run", str(ROOT / "configs" / "deformation_transfer_cat_lion.yaml"), "--out", str(out),
                 "--set", "source.stop=2", "--set", "output.gif_size=64", "--set", "run.progress=false"])
    assert code == 0
    d = np.load(out / "transfer.npz")["desired"]
    assert d.shape == (2, 5000, 3) and np.isfinite(d).all()
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["edge_length_distortion"]["target"]["0"]["median"] < 0.1


# ---------------------------------------------------------------------------------- renderer
def _quad(z=0.0, x0=-1.0, x1=1.0):
    v = np.array([[x0, -1, z], [x1, -1, z], [x1, 1, z], [x0, 1, z]], dtype=float)
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def test_render_square_fills_the_frame_and_faces_light():
    v, f = _quad()
    img = render_meshes(torch.tensor(v)[None], torch.tensor(f), size=(40, 40), view="front", margin=0.0,
                        color=(1.0, 1.0, 1.0), background=(0.0, 0.0, 0.0))
    assert img.shape == (1, 40, 40, 3) and img.dtype == np.uint8
    assert (img[0] == 255).all()  # facing the headlight: full Lambert shade, every pixel covered


def test_render_zbuffer_and_views():
    near, f = _quad(z=1.0, x0=-1.0, x1=0.0)
    far, _ = _quad(z=-1.0)
    v = np.vstack([far, near])
    faces = np.vstack([f, f + 4])
    # tilt the near quad so its shade differs from the far one's
    v[4:, 2] += 0.5 * v[4:, 0]
    img = render_meshes(v, faces, size=(64, 64), view="front", margin=0.1, background=(0, 0, 0))[0]
    left, right = img[32, 12], img[32, 52]
    assert left.sum() > 0 and right.sum() > 0 and not np.array_equal(left, right)  # near quad wins on the left
    back = render_meshes(v, faces, size=(64, 64), view="back", margin=0.1, background=(0, 0, 0))[0]
    # from behind, the far quad is the nearer one and hides the tilted quad: one shade everywhere
    assert np.array_equal(back[32, 12], back[32, 52])
    np.testing.assert_allclose(view_rotation("side") @ [1.0, 0, 0], [0, 0, 1], atol=1e-12)  # +x looks at us
    with pytest.raises(InputError, match="view"):
        render_meshes(v, faces, view="diagonal")


def test_render_matches_naive_rasteriser():
    rng = np.random.default_rng(0)
    v = rng.uniform(-1, 1, size=(12, 3))
    f = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8], [9, 10, 11]])
    h = w = 24
    img = render_meshes(v, f, size=(h, w), margin=0.0, bounds=np.array([[-1, -1], [1, 1]]),
                        color=(1, 1, 1), background=(0, 0, 0))[0, ..., 0]
    # naive: per pixel centre, test every triangle, keep the nearest (largest z)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    shade = 0.25 + 0.75 * np.abs(n[:, 2]) / np.linalg.norm(n, axis=1)
    want = np.zeros((h, w))
    for r in range(h):
        for c in range(w):
            x, y = (c + 0.5) / w * 2 - 1, 1 - (r + 0.5) / h * 2
            best = -np.inf
            for t, (i, j, k) in enumerate(f):
                a, b, cc = v[i], v[j], v[k]
                m = np.array([[b[0] - a[0], cc[0] - a[0]], [b[1] - a[1], cc[1] - a[1]]])
                if abs(np.linalg.det(m)) < 1e-12:
                    continue
                l1, l2 = np.linalg.solve(m, [x - a[0], y - a[1]])
                if l1 >= -1e-9 and l2 >= -1e-9 and l1 + l2 <= 1 + 1e-9:
                    z = a[2] + l1 * (b[2] - a[2]) + l2 * (cc[2] - a[2])
                    if z > best:
                        best, want[r, c] = z, shade[t]
    np.testing.assert_allclose(img, np.clip(want * 255 + 0.5, 0, 255).astype(np.uint8), atol=1)


def test_side_by_side():
    a = np.zeros((3, 10, 8, 3), dtype=np.uint8)
    b = np.full((3, 6, 5, 3), 7, dtype=np.uint8)
    out = side_by_side(a, b, gap=2)
    assert out.shape == (3, 10, 15, 3)
    assert (out[:, :6, 10:] == 7).all() and (out[:, 6:, 10:] == 255).all() and (out[:, :, 8:10] == 255).all()
    with pytest.raises(InputError, match="same number of frames"):
        side_by_side(a, b[:2])
