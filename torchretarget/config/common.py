"""Sections shared by every task's config."""
from __future__ import annotations

from dataclasses import dataclass

from .schema import option


@dataclass
class RunSection:
    """How a run executes (not what it computes)."""

    seed: int = option(0, "seed for every random choice of the run", min=0)
    device: str = option("cpu", "torch device ('cpu', 'cuda', 'cuda:1'); this version's pipelines run on the CPU "
                                "(their tensors are small) and warn when another device is named")
    threads: int = option(0, "torch CPU threads; 0 keeps torch's default", min=0)
    progress: bool = option(True, "show tqdm progress bars on stderr")
