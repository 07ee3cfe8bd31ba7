"""Sprite sheets: the grid, the JSON frame table, and bad input."""
import json

import imageio.v3 as iio
import numpy as np
import pytest
import torch

from torchretarget.core.errors import InputError
from torchretarget.render.spritesheet import sheet_layout, write_spritesheet


def test_layout():
    assert sheet_layout(1) == (1, 1)
    assert sheet_layout(8) == (3, 3)
    assert sheet_layout(9) == (3, 3) and sheet_layout(10) == (3, 4)
    assert sheet_layout(5, columns=2) == (3, 2)
    assert sheet_layout(3, columns=10) == (1, 3)
    with pytest.raises(InputError, match="columns"):
        sheet_layout(3, columns=0)
    with pytest.raises(InputError, match="frames"):
        sheet_layout(0)


def test_table_addresses_every_frame(tmp_path):
    frames = torch.rand(7, 4, 5, 6)  # RGBA, 5 x 6 pixels
    table = write_spritesheet(tmp_path / "spritesheet.png", frames, fps=8, columns=3)
    sheet = iio.imread(tmp_path / "spritesheet.png")
    assert sheet.shape == (15, 18, 4)
    assert json.loads((tmp_path / "spritesheet.json").read_text()) == table
    assert table["meta"]["grid"] == {"rows": 3, "columns": 3} and table["meta"]["image"] == "spritesheet.png"
    expected = (np.clip(frames.numpy(), 0, 1) * 255 + 0.5).astype(np.uint8).transpose(0, 2, 3, 1)
    for i, entry in enumerate(table["frames"]):
        r = entry["frame"]
        assert (r["x"], r["y"], r["w"], r["h"]) == ((i % 3) * 6, (i // 3) * 5, 6, 5)
        assert entry["duration"] == 125.0 and entry["filename"] == f"frame_{i:04d}"
        assert np.array_equal(sheet[r["y"]:r["y"] + 5, r["x"]:r["x"] + 6], expected[i])
    assert not sheet[10:, 6:].any()  # the unused cells are transparent
    assert not list(tmp_path.glob(".*tmp*"))
    with pytest.raises(InputError, match="fps"):
        write_spritesheet(tmp_path / "x.png", frames, fps=0)
