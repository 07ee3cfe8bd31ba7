"""Shape and value checks for public functions.

Public functions validate their inputs in their first lines with these helpers; private helpers
trust their inputs. Messages say what was expected and what came.
"""
from __future__ import annotations

from typing import Optional, Sequence, Union

import numpy as np
import torch

from .errors import InputError

Dim = Union[int, str, None]


def as_tensor(x, name: str, dtype: Optional[torch.dtype] = None, device=None) -> torch.Tensor:
    """Coerce ``x`` (tensor, array, nested list) to a tensor, naming ``name`` on failure."""
    if isinstance(x, torch.Tensor):
        t = x
    else:
        try:
            t = torch.as_tensor(np.asarray(x))
        except (TypeError, ValueError) as exc:
            raise InputError(f"{name}: expected an array-like of numbers, got {type(x).__name__} ({exc})") from None
    if dtype is not None or device is not None:
        t = t.to(dtype=dtype or t.dtype, device=device or t.device)
    return t


def check_shape(t: torch.Tensor, name: str, shape: Sequence[Dim]) -> dict:
    """Check ``t.shape`` against ``shape``; ints must match, strings name sizes that must agree.

    ``None`` matches any size. Returns the sizes bound to the string names, e.g.
    ``check_shape(pts, "points", ("B", "N", 2)) -> {"B": 4, "N": 150}``.
    """
    spec = "x".join(str(s) if s is not None else "*" for s in shape)
    if t.dim() != len(shape):
        raise InputError(f"{name}: expected shape {spec}, got {tuple(t.shape)}")
    bound: dict = {}
    for size, want in zip(t.shape, shape):
        if want is None:
            continue
        if isinstance(want, int):
            if size != want:
                raise InputError(f"{name}: expected shape {spec}, got {tuple(t.shape)}")
        else:
            if want in bound and bound[want] != size:
                raise InputError(f"{name}: expected shape {spec} with consistent {want}, got {tuple(t.shape)}")
            bound[want] = size
    return bound


def has_values(t: torch.Tensor) -> bool:
    """Whether ``t`` holds data (not a ``meta`` tensor, which carries shape, dtype and device only): checks
    of values skip the tensors that have none."""
    return t.device.type != "meta"


def check_finite(t: torch.Tensor, name: str) -> None:
    """Refuse NaN and infinite values, saying where the first one is (a ``meta`` tensor has no values: its
    shape-only runs skip the check)."""
    if t.is_floating_point() and not has_values(t):
        return
    if t.is_floating_point() and not bool(torch.isfinite(t).all()):
        bad = torch.nonzero(~torch.isfinite(t))[0].tolist()
        raise InputError(f"{name}: expected finite values, found {t[tuple(bad)].item()} at index {tuple(bad)}")


def check_batched(t: torch.Tensor, name: str, shape: Sequence[Dim]) -> tuple[torch.Tensor, dict, bool]:
    """``t`` of ``shape`` or of ``("B", *shape)``: returns ``(batched t, bound sizes, whether it was unbatched)``.

    The error names both accepted shapes and the shape that was given (not the batched one).
    """
    unbatched = t.dim() == len(shape)
    full = ("B", *shape)
    try:
        bound = check_shape(t.unsqueeze(0) if unbatched else t, name, full)
    except InputError:
        spec = "x".join(str(s) if s is not None else "*" for s in shape)
        raise InputError(f"{name}: expected shape {spec} or Bx{spec}, got {tuple(t.shape)}") from None
    return (t.unsqueeze(0) if unbatched else t), bound, unbatched


def batchify(t: torch.Tensor, unbatched_dim: int) -> tuple[torch.Tensor, bool]:
    """Add a leading batch dimension when ``t`` has ``unbatched_dim`` dims; report whether it did."""
    if t.dim() == unbatched_dim:
        return t.unsqueeze(0), True
    return t, False
