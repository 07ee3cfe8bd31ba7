"""Parameter curves: a grid of small plots, one per rig parameter, over time.

Convention: x is time in seconds (frame / fps), y the parameter in its own unit.
"""
from __future__ import annotations

import math
import pathlib
from typing import Optional, Sequence, Union

import numpy as np

from ..core.checks import as_tensor, check_finite
from ..core.errors import InputError
from ..io.files import atomic_path


def plot_param_curves(path: Union[str, pathlib.Path], names: Sequence[str], values, fps: float, before=None,
                      keyframes: Optional[Sequence[int]] = None, title: Optional[str] = None,
                      ncols: Optional[int] = None) -> pathlib.Path:
    """Write a PNG with one small curve per parameter, atomically.

    Args:
        path: the ``.png`` to write.
        names: ``P`` parameter names (subplot titles).
        values: ``(F, P)`` parameter values.
        fps: frames per second (x axis in seconds).
        before: optional ``(F, P)`` values drawn dashed underneath (e.g. before refinement, or the
            ground truth).
        keyframes: frame indices marked with vertical lines.
        title: figure title.
        ncols: columns of the grid (default about the square root of ``P``).

    Returns:
        The path written.

    Raises:
        InputError: shapes that disagree, non-finite values, a non-positive fps.
    """
    vals = as_tensor(values, "values").double()
    if vals.dim() != 2 or vals.shape[1] != len(names) or vals.shape[0] == 0:
        raise InputError(f"values: expected shape (F, {len(names)}) with F > 0, got {tuple(vals.shape)}")
    check_finite(vals, "values")
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise InputError(f"fps: expected a positive number, got {fps!r}")
    ref = None
    if before is not None:
        ref = as_tensor(before, "before").double()
        if ref.shape != vals.shape:
            raise InputError(f"before: expected shape {tuple(vals.shape)} like values, got {tuple(ref.shape)}")
        ref = ref.numpy()
    import matplotlib

    matplotlib.use("Agg", force=False)  # no display needed; a no-op if another backend is already set
    import matplotlib.pyplot as plt

    v = vals.numpy()
    f, p = v.shape
    t = np.arange(f) / float(fps)
    ncols = ncols or max(1, math.ceil(math.sqrt(p)))
    nrows = math.ceil(p / ncols)
    # a few curves get bigger panels, so a single edited curve is still readable with its title
    panel_w, panel_h = (5.0, 2.8) if p <= 2 else (3.2, 2.0) if p <= 6 else (2.2, 1.5)
    fig, axes = plt.subplots(nrows, ncols, figsize=(panel_w * ncols, panel_h * nrows + (0.5 if title else 0)),
                             squeeze=False, sharex=True)
    try:
        for k in range(nrows * ncols):
            ax = axes[k // ncols][k % ncols]
            if k >= p:
                ax.axis("off")
                continue
            if ref is not None:
                ax.plot(t, ref[:, k], color="0.6", lw=1.0, ls="--")
            ax.plot(t, v[:, k], color="tab:blue", lw=1.2)
            for kf in keyframes or []:
                if 0 <= kf < f:
                    ax.axvline(kf / fps, color="tab:red", lw=0.8, alpha=0.7)
            ax.set_title(str(names[k]), fontsize=7 if p > 6 else 9)
            ax.tick_params(labelsize=6 if p > 6 else 8)
            if k // ncols == nrows - 1 or k + ncols >= p:
                ax.set_xlabel("seconds", fontsize=6 if p > 6 else 8)
        if title:
            fig.suptitle(title, fontsize=10)
        fig.tight_layout()
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png", dpi=80)
    finally:
        plt.close(fig)
    return pathlib.Path(path)
