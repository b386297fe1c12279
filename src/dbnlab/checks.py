"""Checks of the parameters that the library's functions take, each raising
:class:`dbnlab.errors.ParameterError` that names the parameter and the value."""

from __future__ import annotations

from typing import Any

import numpy as np

from dbnlab.errors import ParameterError


def require_generator(rng: Any, what: str = "rng") -> np.random.Generator:
    """``rng`` when it is a ``numpy.random.Generator`` (every random draw takes one explicitly)."""
    if not isinstance(rng, np.random.Generator):
        raise ParameterError(f"{what} must be a numpy Generator (np.random.default_rng(seed)), got {rng!r}")
    return rng


def require_int(value: Any, what: str, *, minimum: int | None = None) -> int:
    """``value`` as an int when it is a whole number (not a bool, not a float) >= ``minimum``."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise ParameterError(f"{what} must be a whole number, got {value!r}")
    if minimum is not None and value < minimum:
        raise ParameterError(f"{what} must be >= {minimum}, got {value!r}")
    return int(value)


def require_real(value: Any, what: str, *, minimum: float | None = None) -> float:
    """``value`` as a float when it is a finite real number (not a bool, not a string) >=
    ``minimum``."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | float | np.integer | np.floating):
        raise ParameterError(f"{what} must be a number, got {value!r}")
    if not np.isfinite(value):
        raise ParameterError(f"{what} must be finite, got {value!r}")
    if minimum is not None and value < minimum:
        raise ParameterError(f"{what} must be >= {minimum}, got {value!r}")
    return float(value)
