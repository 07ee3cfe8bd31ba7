"""write_gif's ``workers``: the threads quantising the frames, the same bytes for any number, bad values refused
by name, and ``run.threads`` handed to it by the runs."""
import concurrent.futures

import numpy as np
import pytest
import yaml

from torchretarget.core.errors import InputError
from torchretarget.io import animation
from torchretarget.io.animation import write_gif


def _frames(n=6):
    """``(n, 40, 50, 3)`` uint8: many colours (a median cut per frame that differs), one frame repeated."""
    rng = np.random.default_rng(0)
    smooth = np.linspace(0, 1, 40 * 50 * 3).reshape(40, 50, 3)
    frames = np.stack([(np.roll(smooth, 7 * k, 1) * 255 + rng.integers(0, 30, (40, 50, 3))).clip(0, 255)
                       for k in range(n)]).astype(np.uint8)
    frames[3] = frames[2]
    return frames


@pytest.fixture
def pools(monkeypatch):
    """The ``max_workers`` of every thread pool the writer opens."""
    seen = []
    real = concurrent.futures.ThreadPoolExecutor

    def pool(max_workers=None, **kw):
        seen.append(max_workers)
        return real(max_workers, **kw)

    monkeypatch.setattr(concurrent.futures, "ThreadPoolExecutor", pool)
    return seen


def test_any_number_of_workers_writes_the_same_bytes(tmp_path, pools, monkeypatch):
    frames = _frames()
    ref = write_gif(tmp_path / "one.gif", frames, fps=7.0, workers=1).read_bytes()
    assert pools == []  # one thread: the caller's, no pool
    for workers, pool in ((2, 2), (3, 3), (16, 6)):  # (a pool of at most one thread per frame)
        pools.clear()
        assert write_gif(tmp_path / f"w{workers}.gif", frames, fps=7.0, workers=workers).read_bytes() == ref
        assert pools == [pool], workers
    # None: the load average's choice, as before the argument
    import os
    import torch
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    monkeypatch.setattr(torch, "get_num_threads", lambda: 4)
    for load, pool in ((0.5, [animation.GIF_WORKERS]), (1.5, [])):
        monkeypatch.setattr(os, "getloadavg", lambda: (load, load, load))
        pools.clear()
        assert write_gif(tmp_path / f"none{load}.gif", frames, fps=7.0).read_bytes() == ref
        assert pools == pool, load
    # ... and never more than torch's threads (a batch's one-thread shot quantises on its own thread)
    monkeypatch.setattr(os, "getloadavg", lambda: (0.5, 0.5, 0.5))
    monkeypatch.setattr(torch, "get_num_threads", lambda: 1)
    pools.clear()
    assert write_gif(tmp_path / "none_one.gif", frames, fps=7.0).read_bytes() == ref
    assert pools == []
    assert write_gif(tmp_path / "np.gif", frames, fps=7.0, workers=np.int64(2)).read_bytes() == ref


@pytest.mark.parametrize("workers", [0, -1, "2", 1.5, 2.0, True])
def test_a_bad_worker_count_is_refused_by_name(tmp_path, workers):
    with pytest.raises(InputError, match=r"^workers: expected None .* or an integer >= 1, got ") as info:
        write_gif(tmp_path / "bad.gif", _frames(), workers=workers)
    assert repr(workers) in str(info.value)
    assert not list(tmp_path.iterdir())  # refused before anything is written


@pytest.mark.parametrize("threads, expected", [(0, None), (1, 1), (3, 3)])
def test_run_threads_reach_the_gif_writer(tmp_path, monkeypatch, threads, expected):
    """A config run hands ``run.threads`` (0: None, the load heuristic) to every GIF it writes
    (motion_to_drawing: animation.gif and side_by_side.gif, through the cartoon target's renderer)."""
    from mocap_files import write_bvh, write_character
    from torchretarget.cli import main

    seen = []
    real = animation._quantised
    monkeypatch.setattr(animation, "_quantised", lambda arr, workers: seen.append(workers) or real(arr, workers))
    write_bvh(tmp_path / "clip.bvh")
    write_character(tmp_path / "drawing")
    cfg = {"task": "motion_to_drawing", "motion": {"bvh": "clip.bvh", "fps": None},
           "character": {"folder": "drawing", "mesh": {"max_edge": 24.0},
                         "render": {"png_frames": False, "spritesheet": False, "debug_overlay": False,
                                    "mp4": False}},
           "run": {"progress": False, "threads": threads}}
    (tmp_path / "mtd.yaml").write_text(yaml.safe_dump(cfg))
    assert main(["run", str(tmp_path / "mtd.yaml"), "--out", str(tmp_path / "run")]) == 0
    assert seen == [expected, expected]
