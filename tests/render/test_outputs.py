"""The per-frame output path of a retargeting run: the float -> uint8 conversion done once, the mesh
overlay's edge pixels, the PNG writers (faster zlib level, the same pixels), against naive references."""
import numpy as np
import torch

from torchretarget.io.animation import to_uint8_frames, write_gif, write_png_frames
from torchretarget.mesh2d.triangulate import triangulate_silhouette
from torchretarget.render.mesh_overlay import draw_mesh_overlay
from torchretarget.render.spritesheet import write_spritesheet


def _numpy_uint8(frames: torch.Tensor) -> np.ndarray:
    """The conversion as numpy wrote it: (F, C, H, W) floats -> (F, H, W, 3) uint8."""
    arr = frames.numpy().transpose(0, 2, 3, 1)
    arr = (np.clip(arr, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    return np.repeat(arr, 3, axis=-1) if arr.shape[-1] == 1 else arr


def test_uint8_frames_are_numpys_bytes():
    x = torch.rand(3, 3, 20, 30) * 1.2 - 0.1
    x[0, 0, 0, :7] = torch.tensor([0.5 / 255, 1.5 / 255, 2.5 / 255, 254.5 / 255, 0.99999, 1e-9, 0.0])  # half-way cases
    for frames in (x, x.double(), x[:, :1], torch.cat([x, x[:, :1]], 1)):
        out = to_uint8_frames(frames)
        assert out.dtype == np.uint8 and out.flags["C_CONTIGUOUS"]
        assert np.array_equal(out, _numpy_uint8(frames))
    hwc = (torch.rand(2, 5, 6, 3) * 255).to(torch.uint8)  # uint8 frames pass through
    assert np.array_equal(to_uint8_frames(hwc), hwc.numpy())


def test_tensors_and_arrays_take_one_conversion():
    # the same frames as a tensor, a numpy array (channels first or last), a non-contiguous view: the same
    # bytes, and the input left as it was
    torch.manual_seed(0)
    x = torch.rand(2, 4, 9, 11) * 1.4 - 0.2
    before = x.clone()
    ref = _numpy_uint8(x)
    for frames in (x, x.numpy(), x.numpy().transpose(0, 2, 3, 1), x.permute(0, 2, 3, 1),
                   x.permute(0, 1, 3, 2).transpose(2, 3)):
        assert np.array_equal(to_uint8_frames(frames), ref)
    assert torch.equal(x, before)
    assert np.array_equal(to_uint8_frames(x[:, 0].numpy()), np.repeat(ref[..., :1], 3, -1))  # (F, H, W) grey
    assert np.array_equal(to_uint8_frames(torch.ones(1, 3, 4, 5, dtype=torch.bfloat16)), np.full((1, 4, 5, 3), 255))
    for half in (x.half(), x.bfloat16()):  # scaled in float32 (bfloat16 cannot hold 255.5)
        assert np.array_equal(to_uint8_frames(half), _numpy_uint8(half.float()))
    assert np.array_equal(to_uint8_frames(np.ones((1, 1, 2, 2), dtype=np.int64)), np.full((1, 2, 2, 3), 255))


def _naive_overlay(frames, vertices, faces, opacity=0.6, colour=(0.1, 0.3, 0.9)):
    """Each mesh edge sampled as draw_mesh_overlay samples it, every distinct pixel blended once."""
    out = frames.permute(0, 2, 3, 1).numpy().copy()
    B, H, W, _ = out.shape
    e = {tuple(sorted(p)) for f in faces.tolist() for p in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0]))}
    e = np.array(sorted(e))
    for b in range(B):
        v = vertices[b].numpy()
        n = max(int(np.ceil(np.abs(v[e[:, 1]] - v[e[:, 0]]).max())) + 1, 2)
        seen = set()
        for i, j in e:
            for t in np.linspace(0.0, 1.0, n):
                x, y = np.rint(v[i] + t * (v[j] - v[i])).astype(int)
                if 0 <= x < W and 0 <= y < H:
                    seen.add((y, x))
        for y, x in seen:
            out[b, y, x] = (1 - opacity) * out[b, y, x] + opacity * np.asarray(colour, dtype=np.float32)
    return out


def test_mesh_overlay_blends_each_edge_pixel_once():
    mask = torch.zeros(40, 50, dtype=torch.bool)
    mask[6:34, 8:44] = True
    mesh = triangulate_silhouette(mask.numpy(), max_edge=6.0)
    verts = torch.stack([mesh.vertices, mesh.vertices * 0.9 + 3.0]).to(torch.float64)
    verts[1, :4] += torch.tensor([-20.0, 0.0])  # some edges leave the frame
    frames = torch.rand(2, 3, 40, 50)
    out = draw_mesh_overlay(frames, verts, mesh.faces)
    assert np.array_equal(out.permute(0, 2, 3, 1).numpy(), _naive_overlay(frames, verts, mesh.faces))


def test_png_writers_keep_every_pixel(tmp_path):
    import imageio.v3 as iio
    frames = torch.rand(3, 4, 17, 23)
    paths = write_png_frames(tmp_path / "frames", frames)
    want = _numpy_uint8(frames)
    assert all(np.array_equal(iio.imread(p), want[i]) for i, p in enumerate(paths))
    write_spritesheet(tmp_path / "sheet.png", frames, columns=2)
    sheet = iio.imread(tmp_path / "sheet.png")
    assert np.array_equal(sheet[17:34, 0:23], want[2]) and np.array_equal(sheet[0:17, 23:46], want[1])


def test_gif_bytes_are_pillows_own(tmp_path):
    """Frames quantised on threads, then handed to Pillow's writer: the bytes imageio's Pillow writer made
    from the RGB frames (many colours, a repeated frame, one frame, RGBA on white, one thread)."""
    import imageio.v3 as iio

    rng = np.random.default_rng(0)
    smooth = np.linspace(0, 1, 40 * 50 * 3).reshape(40, 50, 3)
    frames = np.stack([(np.roll(smooth, 7 * k, 1) * 255 + rng.integers(0, 30, (40, 50, 3))).clip(0, 255)
                       for k in range(5)]).astype(np.uint8)
    frames[3] = frames[2]  # Pillow merges a repeated frame into the previous one's duration
    rgba = np.concatenate([frames, rng.integers(0, 256, (5, 40, 50, 1), dtype=np.uint8)], -1)
    on_white = (rgba[..., :3] * (rgba[..., 3:] / 255.0).astype(np.float32)
                + 255.0 * (1.0 - (rgba[..., 3:] / 255.0).astype(np.float32)) + 0.5).astype(np.uint8)
    for name, given, rgb in (("many", frames, frames), ("one", frames[:1], frames[:1]), ("rgba", rgba, on_white)):
        for workers in (2, 1):
            ours = write_gif(tmp_path / f"{name}{workers}.gif", given, fps=7.0, workers=workers)
            iio.imwrite(tmp_path / f"{name}_ref.gif", list(rgb), extension=".gif", duration=1000.0 / 7.0, loop=0)
            assert ours.read_bytes() == (tmp_path / f"{name}_ref.gif").read_bytes(), (name, workers)
    assert iio.imread(tmp_path / "many2.gif").shape[0] == 4  # the repeat merged: a real multi-frame GIF


def test_gif_threads_only_where_a_core_is_free(monkeypatch):
    import os

    from torchretarget.io import animation

    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    monkeypatch.setattr(os, "getloadavg", lambda: (0.5, 0.5, 0.5))
    assert animation._gif_workers() == animation.GIF_WORKERS == 2
    monkeypatch.setattr(os, "getloadavg", lambda: (1.5, 0.5, 0.5))  # both cores busy
    assert animation._gif_workers() == 1
