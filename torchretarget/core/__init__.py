"""Shared machinery: errors, checks."""
from .errors import ConfigError, ConvergenceError, InputError, OutputError, RetargetError, RetargetWarning
from .checks import as_tensor, batchify, check_finite, check_shape

__all__ = [
    "RetargetError", "ConfigError", "InputError", "ConvergenceError", "OutputError", "RetargetWarning",
    "as_tensor", "batchify", "check_finite", "check_shape",
]
