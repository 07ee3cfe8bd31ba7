"""Sections shared by every task's config."""
from __future__ import annotations

from dataclasses import dataclass

from ..core.errors import ConfigError
from .schema import option


@dataclass
class RunSection:
    """How a run executes (not what it computes)."""

    seed: int = option(0, "seed for every random choice of the run", min=0)
    device: str = option("cpu", "torch device ('cpu', 'cuda', 'cuda:1', 'mps'), checked against this machine; "
                                "this version's stages run on the CPU, and a run naming another device records "
                                "a warning that says which stage stays there and why (docs/rigs.md, "
                                "Devices)")
    threads: int = option(0, "torch CPU threads, and the threads quantising each GIF's frames; 0 keeps torch's "
                             "default, and the GIF writer uses two threads where a core is free (load average)",
                          min=0)
    progress: bool = option(True, "show tqdm progress bars on stderr")


def check_device(device: str, key: str = "run.device") -> None:
    """Refuse a device this machine does not have (or that torch does not name), naming ``key``.

    Checked by ``validate`` and before a run starts (not when a config is loaded: a config may be written
    on one machine for another).

    Raises:
        ConfigError: not a torch device, not one of cpu/cuda/mps, or not available here.
    """
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, ValueError) as exc:
        raise ConfigError(f"{key}: expected a torch device ('cpu', 'cuda', 'cuda:1', 'mps'), got {device!r} "
                          f"({exc})") from None
    if dev.type == "cpu":
        return
    if dev.type == "cuda":
        n = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if n == 0:
            raise ConfigError(f"{key}: expected a device this machine has, got {device!r}: torch sees no CUDA "
                              f"device (torch {torch.__version__}, CUDA build: {torch.version.cuda or 'no'}); "
                              "use 'cpu'")
        if dev.index is not None and dev.index >= n:
            raise ConfigError(f"{key}: expected cuda:0..cuda:{n - 1} (this machine has {n} CUDA device"
                              f"{'s' if n > 1 else ''}), got {device!r}")
        return
    if dev.type == "mps":
        if not torch.backends.mps.is_available():
            raise ConfigError(f"{key}: expected a device this machine has, got {device!r}: MPS is not available; "
                              "use 'cpu'")
        return
    raise ConfigError(f"{key}: expected 'cpu', 'cuda', 'cuda:N' or 'mps', got {device!r}")


def check_frame_range(key: str, start: int, stop) -> None:
    """A section's ``start``/``stop`` frame range (``stop`` None: to the end); ``key`` names the section as the
    error should (``"source"``, ``"refine.desired"``)."""
    if stop is not None and stop <= start:
        raise ConfigError(f"{key}.stop: expected a value > {key}.start ({start}), got {stop}")

