"""Loading clips (folders, globs, GIF, MP4, single images), images and masks."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from PIL import Image

from torchretarget.core.errors import InputError
from torchretarget.io import Clip, load_frames, load_image, load_mask, write_masks
from torchretarget.io.animation import write_gif, write_mp4
from torchretarget.io.frames import natural_key


def _solid(h, w, rgb, a=255):
    arr = np.zeros((h, w, 4), np.uint8)
    arr[..., :3] = rgb
    arr[..., 3] = a
    return arr


def _write_rgb(path, value, h=12, w=16):
    arr = np.full((h, w, 3), value, np.uint8)
    Image.fromarray(arr, "RGB").save(path)
    return arr


# ---------------------------------------------------------------- folders, globs, lists, single images

def test_folder_natural_sort_and_values(tmp_path):
    for i in (10, 2, 1):
        _write_rgb(tmp_path / f"walk{i}.png", i * 10)
    (tmp_path / "notes.txt").write_text("not a frame")
    (tmp_path / ".hidden.png").write_bytes(b"junk")  # hidden: ignored, not an error
    clip = load_frames(tmp_path)
    assert isinstance(clip, Clip)
    assert clip.names == ["walk1.png", "walk2.png", "walk10.png"]
    assert clip.images.shape == (3, 4, 12, 16) and clip.images.dtype == torch.float32
    for k, i in enumerate((1, 2, 10)):
        assert torch.allclose(clip.images[k, :3], torch.full((3, 12, 16), i * 10 / 255.0))
    assert torch.all(clip.images[:, 3] == 1.0)
    assert clip.has_alpha is False and clip.fps is None and clip.source == str(tmp_path)


def test_natural_key_orders_numbers_as_numbers():
    names = ["a10.png", "a2.png", "A1.png", "b.png", "a2b.png"]
    assert sorted(names, key=natural_key) == ["A1.png", "a2.png", "a2b.png", "a10.png", "b.png"]


def test_rgba_png_keeps_alpha(tmp_path):
    arr = _solid(8, 10, (200, 10, 30), 255)
    arr[2:5, 3:7, 3] = 0
    arr[0, 0, 3] = 128
    Image.fromarray(arr, "RGBA").save(tmp_path / "f0.png")
    clip = load_frames(tmp_path / "f0.png")
    alpha = clip.images[0, 3]
    assert clip.has_alpha is True and clip.names == ["f0.png"]
    assert torch.equal(alpha == 0, torch.from_numpy(arr[..., 3] == 0))
    assert alpha[0, 0].item() == pytest.approx(128 / 255.0)


def test_palette_png_with_trns(tmp_path):
    idx = np.zeros((9, 11), np.uint8)
    idx[2:7, 3:8] = 1
    idx[4, 5] = 2
    img = Image.fromarray(idx, "P")
    img.putpalette([0, 0, 0, 255, 0, 0, 0, 0, 255] + [0] * (256 * 3 - 9))
    img.save(tmp_path / "p.png", transparency=bytes([0, 255, 100]))  # per-index alpha (tRNS)
    assert Image.open(tmp_path / "p.png").mode == "P"
    im = load_frames(tmp_path / "p.png").images[0]
    expected_alpha = np.array([0, 255, 100])[idx] / 255.0
    assert np.allclose(im[3].numpy(), expected_alpha)
    assert np.allclose(im[0].numpy()[idx == 1], 1.0) and np.allclose(im[2].numpy()[idx == 2], 1.0)


def test_gray_alpha_and_16bit_gray(tmp_path):
    la = np.zeros((6, 7, 2), np.uint8)
    la[..., 0] = 90
    la[1:4, 2:5, 1] = 255
    Image.fromarray(la, "LA").save(tmp_path / "la.png")
    im = load_image(tmp_path / "la.png")
    assert im.shape == (4, 6, 7)
    assert np.allclose(im[3].numpy(), la[..., 1] / 255.0)
    assert np.allclose(im[:3].numpy(), 90 / 255.0)
    g16 = np.zeros((5, 5), np.uint16)
    g16[0, 0], g16[1, 1] = 65535, 32768
    Image.fromarray(g16).save(tmp_path / "g16.png")
    im16 = load_image(tmp_path / "g16.png")
    assert im16[0, 0, 0].item() == pytest.approx(1.0) and im16[1, 1, 1].item() == pytest.approx(0.5, abs=0.01)
    assert im16[3].min().item() == 1.0


def test_jpeg_and_glob(tmp_path):
    for i in (3, 1, 12):
        Image.fromarray(np.full((16, 16, 3), 40 * (i % 5), np.uint8)).save(tmp_path / f"x{i}.jpg", quality=95)
    _write_rgb(tmp_path / "x2.png", 7, 16, 16)
    clip = load_frames(str(tmp_path / "x*.jpg"))
    assert clip.names == ["x1.jpg", "x3.jpg", "x12.jpg"]
    assert abs(clip.images[1, 0].mean().item() * 255 - 120) < 3  # JPEG is lossy, but not that lossy
    assert clip.has_alpha is False
    both = load_frames(str(tmp_path / "x*"))
    assert both.names == ["x1.jpg", "x2.png", "x3.jpg", "x12.jpg"]


def test_explicit_list_keeps_order(tmp_path):
    for i in (1, 2):
        _write_rgb(tmp_path / f"f{i}.png", i)
    clip = load_frames([tmp_path / "f2.png", tmp_path / "f1.png"])
    assert clip.names == ["f2.png", "f1.png"]


def test_start_stop_step(tmp_path):
    for i in range(7):
        _write_rgb(tmp_path / f"f{i}.png", i)
    clip = load_frames(tmp_path, start=1, stop=6, step=2)
    assert clip.names == ["f1.png", "f3.png", "f5.png"]
    assert torch.allclose(clip.images[:, 0, 0, 0] * 255, torch.tensor([1.0, 3.0, 5.0]))


# ---------------------------------------------------------------- GIF and MP4

def test_gif_transparency_and_fps(tmp_path):
    frames = []
    for i in range(4):
        a = np.zeros((20, 30, 4), np.uint8)
        a[5:15, 4 + 3 * i:14 + 3 * i] = (255, 0, 0, 255)
        frames.append(Image.fromarray(a, "RGBA"))
    path = tmp_path / "clip.gif"
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=50, loop=0, disposal=2)
    clip = load_frames(path)
    assert clip.images.shape == (4, 4, 20, 30)
    assert clip.names == ["frame_0000", "frame_0001", "frame_0002", "frame_0003"]
    assert clip.fps == pytest.approx(20.0) and clip.has_alpha is True
    for i in range(4):
        expected = np.zeros((20, 30), bool)
        expected[5:15, 4 + 3 * i:14 + 3 * i] = True
        assert torch.equal(clip.images[i, 3] > 0.5, torch.from_numpy(expected)), f"frame {i}"
        assert torch.allclose(clip.images[i, 0][torch.from_numpy(expected)], torch.tensor(1.0))
    sub = load_frames(path, start=1, step=2)
    assert sub.names == ["frame_0001", "frame_0003"] and sub.fps == pytest.approx(10.0)
    assert torch.equal(sub.images, clip.images[1::2])


def test_gif_written_by_package_reads_back(tmp_path):
    rng = np.random.default_rng(0)
    frames = np.repeat(np.repeat(rng.random((3, 3, 4, 5)), 4, axis=2), 4, axis=3).astype(np.float32)
    write_gif(tmp_path / "a.gif", frames, fps=8)
    clip = load_frames(tmp_path / "a.gif")
    assert clip.images.shape == (3, 4, 16, 20) and clip.has_alpha is False
    assert clip.fps == pytest.approx(8.0, rel=0.05)
    # GIF quantises to a palette: values come back close, not exact
    assert (clip.images[:, :3] - torch.from_numpy(frames)).abs().mean() < 0.05


def test_big_endian_frames_equal_native_ones(tmp_path):
    # '>f4' (e.g. from a FITS or network buffer) cannot be viewed by torch: it is copied to native order
    from torchretarget.io.animation import to_uint8_frames
    rng = np.random.default_rng(1)
    frames = rng.random((2, 3, 4, 5)).astype(np.float32)
    swapped = frames.astype(">f4")
    assert not swapped.dtype.isnative
    assert to_uint8_frames(swapped).tobytes() == to_uint8_frames(frames).tobytes()
    write_gif(tmp_path / "le.gif", frames)
    write_gif(tmp_path / "be.gif", swapped)
    assert (tmp_path / "be.gif").read_bytes() == (tmp_path / "le.gif").read_bytes()


def test_frames_of_bad_shape_or_none_raise_input_error(tmp_path):
    from torchretarget.io.animation import to_uint8_frames
    with pytest.raises(InputError, match=r"frames: expected FxHxWxC or FxCxHxW, got shape \(4, 5\)"):
        to_uint8_frames(np.zeros((4, 5), dtype=np.float32))
    with pytest.raises(InputError, match="frames: expected at least one frame, got 0"):
        write_gif(tmp_path / "empty.gif", np.zeros((0, 4, 5, 3), dtype=np.uint8))
    assert not (tmp_path / "empty.gif").exists()


def test_mp4_roundtrip(tmp_path):
    colours = [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (1.0, 1.0, 1.0), (0.2, 0.2, 0.2)]
    frames = np.stack([np.broadcast_to(np.array(c, np.float32)[:, None, None], (3, 32, 48)) for c in colours])
    write_mp4(tmp_path / "v.mp4", frames, fps=10)
    clip = load_frames(tmp_path / "v.mp4")
    assert clip.images.shape == (5, 4, 32, 48)
    assert clip.fps == pytest.approx(10.0) and clip.has_alpha is False
    assert clip.names == [f"frame_{i:04d}" for i in range(5)]
    means = clip.images[:, :3].mean(dim=(2, 3))
    assert torch.allclose(means, torch.tensor(colours), atol=0.08)
    sub = load_frames(tmp_path / "v.mp4", start=1, stop=4, step=2)
    assert sub.names == ["frame_0001", "frame_0003"] and sub.fps == pytest.approx(5.0)
    assert torch.allclose(sub.images[:, :3].mean(dim=(2, 3)), torch.tensor([colours[1], colours[3]]), atol=0.08)


# ---------------------------------------------------------------- bad input

def test_missing_path(tmp_path):
    with pytest.raises(InputError, match="nothing_here"):
        load_frames(tmp_path / "nothing_here")


def test_glob_matching_nothing(tmp_path):
    with pytest.raises(InputError, match=r"frames_\*\.png.*matches no file"):
        load_frames(str(tmp_path / "frames_*.png"))


def test_empty_folder(tmp_path):
    (tmp_path / "readme.txt").write_text("x")
    with pytest.raises(InputError, match="no frame image"):
        load_frames(tmp_path)


@pytest.mark.parametrize("content", [b"this is not a png", "truncated"])
def test_corrupt_frame_is_named(tmp_path, content):
    _write_rgb(tmp_path / "f1.png", 1)
    if content == "truncated":
        _write_rgb(tmp_path / "f2.png", 2, 64, 64)
        data = (tmp_path / "f2.png").read_bytes()
        (tmp_path / "f2.png").unlink()
        (tmp_path / "f1.png").unlink()
        for i in (1, 3):
            _write_rgb(tmp_path / f"f{i}.png", i, 64, 64)
        (tmp_path / "f2.png").write_bytes(data[: len(data) // 2])
    else:
        (tmp_path / "f2.png").write_bytes(content)
    with pytest.raises(InputError, match=r"f2\.png.*(unreadable|corrupt)"):
        load_frames(tmp_path)


def test_first_corrupt_frame_in_order_is_named_when_decoding_in_threads(tmp_path):
    for i in range(12):  # >= 8 frames: decoded on a thread pool
        _write_rgb(tmp_path / f"f{i}.png", i)
    (tmp_path / "f9.png").write_bytes(b"broken")
    (tmp_path / "f4.png").write_bytes(b"broken too")
    with pytest.raises(InputError, match=r"f4\.png") as err:
        load_frames(tmp_path)
    assert "f9.png" not in str(err.value)


def test_different_sizes_name_frame_and_sizes(tmp_path):
    _write_rgb(tmp_path / "a1.png", 1, 12, 16)
    _write_rgb(tmp_path / "a2.png", 1, 12, 16)
    _write_rgb(tmp_path / "a3.png", 1, 10, 16)
    _write_rgb(tmp_path / "a4.png", 1, 9, 9)
    with pytest.raises(InputError) as err:
        load_frames(tmp_path)
    msg = str(err.value)
    assert "a3.png" in msg and "16x10" in msg and "16x12" in msg and "a1.png" in msg and "a4.png" not in msg


def test_empty_selection_and_bad_arguments(tmp_path):
    for i in range(3):
        _write_rgb(tmp_path / f"f{i}.png", i)
    with pytest.raises(InputError, match=r"empty selection.*start=5.*3 available"):
        load_frames(tmp_path, start=5)
    with pytest.raises(InputError, match="step"):
        load_frames(tmp_path, step=0)
    with pytest.raises(InputError, match="start"):
        load_frames(tmp_path, start=-1)
    with pytest.raises(InputError, match="stop"):
        load_frames(tmp_path, stop=0)
    with pytest.raises(InputError, match="empty selection"):
        load_frames(tmp_path / "f0.png", start=1)


def test_corrupt_gif_and_mp4_are_named(tmp_path):
    (tmp_path / "bad.gif").write_bytes(b"GIF89a garbage garbage")
    with pytest.raises(InputError, match=r"bad\.gif"):
        load_frames(tmp_path / "bad.gif")
    (tmp_path / "bad.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42 not really a video")
    with pytest.raises(InputError, match=r"bad\.mp4"):
        load_frames(tmp_path / "bad.mp4")


def test_list_with_missing_file(tmp_path):
    _write_rgb(tmp_path / "f1.png", 1)
    with pytest.raises(InputError, match="gone.png"):
        load_frames([tmp_path / "f1.png", tmp_path / "gone.png"])


# ---------------------------------------------------------------- masks

def test_load_mask_threshold_and_write_masks_roundtrip(tmp_path):
    gray = np.array([[0, 127, 128, 255]], np.uint8).repeat(3, 0)
    Image.fromarray(gray, "L").save(tmp_path / "m.png")
    m = load_mask(tmp_path / "m.png")
    assert m.dtype == torch.bool and m.shape == (3, 4)
    assert m[0].tolist() == [False, False, True, True]
    rng = np.random.default_rng(1)
    masks = torch.from_numpy(rng.random((3, 9, 13)) > 0.5)
    paths = write_masks(tmp_path / "masks", masks, names=["walk0.png", "frame_0001", "x.jpg"])
    assert [p.name for p in paths] == ["walk0.png", "frame_0001.png", "x.png"]
    for p, mk in zip(paths, masks):
        assert torch.equal(load_mask(p), mk)
        assert np.asarray(Image.open(p)).max() == 255
    assert not list((tmp_path / "masks").glob(".*"))  # no temporary left behind
    with pytest.raises(InputError, match="names"):
        write_masks(tmp_path / "m2", masks, names=["a", "b"])
    with pytest.raises(InputError, match=r"nope\.png: mask file not found"):
        load_mask(tmp_path / "nope.png")


def test_load_mask_cut_off_key_and_zero_one_masks(tmp_path):
    gray = np.array([[0, 60, 200, 255]], np.uint8)
    Image.fromarray(gray, "L").save(tmp_path / "m.png")
    assert load_mask(tmp_path / "m.png", threshold=0.2).tolist() == [[False, True, True, True]]
    assert load_mask(tmp_path / "m.png", threshold=0.9).tolist() == [[False, False, False, True]]
    # a saved boolean array (values 0 and 1) reads as the booleans, not as near-black
    Image.fromarray(np.array([[0, 1, 1, 0]], np.uint8), "L").save(tmp_path / "b.png")
    assert load_mask(tmp_path / "b.png").tolist() == [[False, True, True, False]]
    with pytest.raises(InputError, match=r"target\.mask: mask file .*nope\.png not found"):
        load_mask(tmp_path / "nope.png", key="target.mask")
    (tmp_path / "bad.png").write_bytes(b"not a png")
    with pytest.raises(InputError, match=r"target\.image: .*bad\.png: unreadable"):
        load_image(tmp_path / "bad.png", key="target.image")


# ---------------------------------------------------------------- real data

def _palette_alpha_reference(path):
    """Alpha of a palette PNG from its indices and tRNS table, without PIL's conversion."""
    img = Image.open(path)
    idx = np.asarray(img)
    trns = img.info["transparency"]
    table = np.full(256, 255, np.uint8)
    if isinstance(trns, int):
        table[trns] = 0
    else:
        table[: len(trns)] = np.frombuffer(trns, np.uint8)
    return table[idx] / 255.0


def test_kenney_palette_frames(shared_data):
    folder = shared_data / "cartoon" / "kenney-toon"
    clip = load_frames(str(folder / "robot_walk*.png"))
    assert clip.names == [f"robot_walk{i}.png" for i in range(8)]
    assert clip.images.shape == (8, 4, 128, 96) and clip.has_alpha
    for name, im in zip(clip.names, clip.images):
        ref = _palette_alpha_reference(folder / name)
        assert np.allclose(im[3].numpy(), ref, atol=1e-6), name
        assert 0.05 < (ref > 0.5).mean() < 0.8
    everything = load_frames(folder)  # the whole folder: 6 characters x (8 walk + idle + jump)
    assert len(everything) == 5 and everything.images.shape[0] == 60
    assert everything.names.index("robot_walk2.png") < everything.names.index("robot_walk7.png")


def test_muybridge_gray_alpha(shared_data):
    folder = shared_data / "cartoon" / "muybridge-horse"
    clip = load_frames(folder)
    assert clip.images.shape == (13, 4, 300, 400) and clip.has_alpha
    assert clip.names[0] == "horse_01.png" and clip.names[-1] == "horse_13.png"
    la = np.asarray(Image.open(folder / "horse_05.png"))
    assert np.allclose(clip.images[4, 3].numpy(), la[..., 1] / 255.0)
    assert np.allclose(clip.images[4, 1].numpy(), la[..., 0] / 255.0)


def test_animated_drawings_mask(shared_data):
    m = load_mask(shared_data / "characters" / "animated-drawings" / "char1" / "mask.png")
    tex = load_image(shared_data / "characters" / "animated-drawings" / "char1" / "texture.png")
    assert m.shape == tex.shape[1:] and 0.05 < m.float().mean().item() < 0.9
