"""Writing outputs whole or not at all: every file goes to a temporary name, then is renamed; reading
a text input with an error that names it."""
from __future__ import annotations

import contextlib
import io
import json
import os
import pathlib
import tempfile
from typing import Any, Iterator

import numpy as np

from ..core.errors import InputError, OutputError


@contextlib.contextmanager
def atomic_path(path) -> Iterator[pathlib.Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only if the block succeeds."""
    path = pathlib.Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + "".join(path.suffixes), dir=path.parent)
        os.close(fd)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write here ({exc.strerror or exc})") from None
    tmp = pathlib.Path(tmp)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; outputs should be readable like any other file
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if hasattr(obj, "detach"):  # torch tensors
        obj = obj.detach().cpu().numpy()
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if np.isfinite(v) else None  # JSON has no NaN; null says "not available"
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, pathlib.PurePath):
        return str(obj)
    return obj


def write_json(path, obj: Any) -> pathlib.Path:
    """Write ``obj`` (tensors and arrays become lists, NaN becomes null) as indented JSON, atomically."""
    text = json.dumps(_jsonable(obj), indent=2)
    return write_text(path, text + "\n")


def write_text(path, text: str) -> pathlib.Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return pathlib.Path(path)


def write_npz(path, **arrays) -> pathlib.Path:
    """Save arrays (tensors allowed) to a compressed ``.npz``, atomically."""
    clean = {k: (v.detach().cpu().numpy() if hasattr(v, "detach") else np.asarray(v)) for k, v in arrays.items()}
    buf = io.BytesIO()
    np.savez_compressed(buf, **clean)
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.getvalue())
    return pathlib.Path(path)


def read_text(path, what: str) -> str:
    """The text of input file ``path`` (UTF-8, a byte-order mark dropped); InputError "no such ``what``"
    or "cannot read it" naming the file."""
    path = pathlib.Path(path)
    try:
        return path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError(f"{path}: no such {what}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read it as a {what}: {exc}") from None
