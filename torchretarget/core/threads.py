"""CPU threads: torch's intra-op thread count, changed only for the duration of a block, and the one
small thread pool the per-pair solvers share (matching, shape contexts, TPS)."""
from __future__ import annotations

import contextlib
import threading
from typing import Iterator, Optional

import torch

MAX_WORKERS = 4
_POOL = None
_POOL_LOCK = threading.Lock()


@contextlib.contextmanager
def torch_threads(n: Optional[int]) -> Iterator[int]:
    """Run the block with ``torch.set_num_threads(n)`` and restore the previous count after it (torch's
    setting is process-wide: a library call must not leave it changed). ``None`` or 0 keeps it."""
    old = torch.get_num_threads()
    if n and int(n) != old:
        torch.set_num_threads(int(n))
    try:
        yield torch.get_num_threads()
    finally:
        if torch.get_num_threads() != old:
            torch.set_num_threads(old)


def shared_pool():
    """A small shared thread pool for per-matrix work that releases the GIL (created on first use)."""
    global _POOL
    if _POOL is None:
        with _POOL_LOCK:
            if _POOL is None:
                from concurrent.futures import ThreadPoolExecutor

                _POOL = ThreadPoolExecutor(MAX_WORKERS, thread_name_prefix="torchretarget")
    return _POOL
