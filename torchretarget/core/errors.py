"""The package's exception and warning types, and :func:`warn`, which raises its warnings.

Every error a user can cause is a :class:`RetargetError`; its message names the file, key or
argument, what was expected and what came. The CLI turns these into exit status 2 without a
traceback, so nothing here should be raised for programming errors (those stay ``TypeError`` etc.).
"""
from __future__ import annotations

import sys
import warnings


class RetargetError(Exception):
    """Base class of all user-facing errors of torchretarget."""


class ConfigError(RetargetError, ValueError):
    """A config file or override is invalid (unknown key, wrong type, value out of range)."""


class InputError(RetargetError, ValueError):
    """Input data is unusable (missing or unreadable file, wrong shape, NaN, empty silhouette...)."""


class ConvergenceError(RetargetError, RuntimeError):
    """An optimisation or solve failed in a way the user can act on (degenerate system...)."""


class OutputError(RetargetError, OSError):
    """An output location cannot be written, or would overwrite a previous run."""


class RetargetWarning(UserWarning):
    """Something was done that the user should know about (a frame failed and was bridged...)."""


def warn(message, category=RetargetWarning) -> None:
    """``warnings.warn`` at the line that called into torchretarget, not at a line of the package.

    The stack level is that of the frame just outside the outermost torchretarget frame, so
    calls between the package's own functions (and through torch or contextlib wrappers between
    them) never leave the warning pointing at library code.
    """
    frame, level, outside = sys._getframe(1), 2, 2
    while frame is not None:
        if frame.f_globals.get("__name__", "").partition(".")[0] == "torchretarget":
            outside = level + 1
        frame, level = frame.f_back, level + 1
    warnings.warn(message, category, stacklevel=outside)
