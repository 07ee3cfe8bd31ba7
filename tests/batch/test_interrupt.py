"""Ctrl-C in the batch's driver: the shots not done are cancelled, batch.json keeps what finished, status 130,
and no folder that looks finished is left by the interrupted shot (a real SIGINT to a subprocess).

The interrupted shot reads its BVH from a named pipe that the test holds: it cannot finish before the
signal, and the signal lands while it runs (its run folder open, its input half read), however loaded
the machine is. No sleep decides anything; the waits below only guard against a hang. The clip and the
drawing are written here (tests/mocap_files.py): the test needs no shared data."""
import errno
import json
import os
import pathlib
import signal
import subprocess
import sys
import threading
import time

import pytest

from mocap_files import write_bvh, write_character

ROOT = pathlib.Path(__file__).resolve().parents[2]
# every shot of one task: Ray runs the shots of one resource shape (a task's memory) in the order given
SHOT = ("task: motion_to_drawing\nname: {name}\nmotion:\n  bvh: {bvh}\n  stop: {stop}\ncharacter:\n"
        "  folder: {character}\n  render:\n    png_frames: false\n    side_by_side: false\n"
        "    debug_overlay: false\n    spritesheet: false\n")
HANG = 600  # seconds: only a hang guard (a shot on a loaded machine takes minutes, never this)


def _open_when_read(fifo: pathlib.Path, proc: subprocess.Popen) -> int:
    """The pipe's write end, opened as soon as a reader has it open (the held shot is reading its BVH)."""
    deadline = time.monotonic() + HANG
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            fd = os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)  # ENXIO while nobody reads
        except OSError as exc:
            if exc.errno != errno.ENXIO:
                raise
            time.sleep(0.05)
            continue
        os.set_blocking(fd, True)
        return fd
    pytest.fail(f"the held shot never read its BVH: {proc.communicate(timeout=HANG)}")


def _feed(fd: int, data: bytes) -> None:
    """The BVH's text, then its end: a Ray worker that got the cancel (a flag, not a signal) leaves the read
    and stops at its next Python line; a reader the signal interrupted has closed the pipe (EPIPE)."""
    try:
        os.write(fd, data)
    except BrokenPipeError:
        pass
    finally:
        os.close(fd)


def _interrupt_batch(tmp_path, *args) -> tuple:
    configs = tmp_path / "configs"
    configs.mkdir()
    fifo, bvh, character = tmp_path / "held.bvh", tmp_path / "clip.bvh", tmp_path / "drawing"
    os.mkfifo(fifo)
    write_bvh(bvh)
    write_character(character)
    (configs / "a.yaml").write_text(SHOT.format(name="a", bvh=bvh, stop=3, character=character))
    (configs / "b_held.yaml").write_text(SHOT.format(name="held", bvh=fifo, stop="null", character=character))
    (configs / "c.yaml").write_text(SHOT.format(name="c", bvh=bvh, stop=3, character=character))
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-m", "torchretarget", "batch", str(configs / "*.yaml"), "--out", str(out),
                             "--no-progress", *args], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        fd = _open_when_read(fifo, proc)  # shot a has finished, b_held is mid-shot
        proc.send_signal(signal.SIGINT)
        threading.Thread(target=_feed, args=(fd, bvh.read_bytes()), daemon=True).start()
        stdout, stderr = proc.communicate(timeout=HANG)
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc.returncode, stdout, stderr, out


@pytest.mark.parametrize("backend", ["sequential", "ray"])
def test_ctrl_c_cancels_the_rest_and_keeps_what_finished(tmp_path, backend):
    if backend == "ray":
        pytest.importorskip("ray", reason="Ray is not installed (pip install -e '.[batch]')")
    code, stdout, stderr, out = _interrupt_batch(tmp_path, *(["--no-ray"] if backend == "sequential" else
                                                              ["--workers", "1"]))
    assert code == 130, (stdout, stderr)
    summary = json.loads((out / "batch.json").read_text())
    assert summary["interrupted"] is True and summary["backend"] == backend
    statuses = {s["shot"]: s["status"] for s in summary["shots"]}
    assert statuses == {"a": "finished", "b_held": "cancelled", "c": "cancelled"}, statuses
    assert "interrupted: 2 shot(s) cancelled" in stderr
    # the interrupted shot left nothing: no b_held folder, no partial folder
    assert sorted(p.name for p in out.iterdir()) == ["a", "batch.json", "index.html"]
    assert (out / "a" / "run.json").is_file()
