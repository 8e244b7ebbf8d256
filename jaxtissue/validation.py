"""Checks of user input: each raises :class:`~jaxtissue.errors.ParameterError` naming the
parameter and its value, as the user typed it. A function checking its own arguments marks
their names, ``check_positive("`t1`", t1)`` (:class:`~jaxtissue.errors.ParameterError`).

Checks see concrete values only: inside ``jit``/``vmap``/``grad`` a traced value passes, since it
was checked when the concrete value entered the library.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np

from .errors import ParameterError


def _concrete(value: Any) -> np.ndarray | None:
    """The value as a numpy array, or None when it is traced (inside jit/vmap/grad)."""
    if isinstance(value, jax.core.Tracer):
        return None
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise ParameterError(f"parameter value {value!r} is not a number") from err


def plain(value: Any) -> str:
    """A number as a user typed it (``0``, ``1e+30``), not an array repr; arrays as lists."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        return repr(value)
    if arr.dtype.kind not in "biuf":
        return repr(value)
    # str of a numpy scalar is its shortest round-trip text in its own precision.
    if arr.ndim == 0:
        return str(arr[()])
    return "[" + ", ".join(str(v) for v in arr.ravel()) + "]"


def check_finite(name: str, value: Any) -> None:
    """Raise ParameterError if a concrete value is NaN or infinite."""
    arr = _concrete(value)
    if arr is not None and not np.all(np.isfinite(arr)):
        raise ParameterError(f"{name} must be finite, got {plain(value)}")


def check_nonnegative(name: str, value: Any) -> None:
    """Raise ParameterError if a concrete value is NaN, infinite or negative."""
    check_finite(name, value)
    arr = _concrete(value)
    if arr is not None and np.any(arr < 0):
        raise ParameterError(f"{name} must be >= 0, got {plain(value)}")


def check_positive(name: str, value: Any) -> None:
    """Raise ParameterError if a concrete value is NaN, infinite or <= 0."""
    check_finite(name, value)
    arr = _concrete(value)
    if arr is not None and np.any(arr <= 0):
        raise ParameterError(f"{name} must be > 0, got {plain(value)}")


def check_count(name: str, value: Any) -> None:
    """Raise ParameterError unless a concrete value is a non-negative integer."""
    check_nonnegative(name, value)
    arr = _concrete(value)
    if arr is not None and np.any(arr != np.round(arr)):
        raise ParameterError(f"{name} must be a non-negative integer, got {plain(value)}")


def check_positive_int(name: str, value: Any, least: int = 1) -> int:
    """``value`` as an int, or ParameterError unless it is a Python or numpy integer (not a
    bool) of at least ``least``: for sizes, counts and capacities (a float such as 2.0 is
    refused, since it is the mark of a mistyped or computed size)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) \
            or value < least:
        need = "a positive integer" if least == 1 else f"an integer >= {least}"
        raise ParameterError(f"{name} must be {need}, got {plain(value)}")
    return int(value)


def check_option(name: str, value: str, allowed: tuple[str, ...]) -> None:
    """Raise ParameterError unless ``value`` is one of ``allowed``."""
    if value not in allowed:
        raise ParameterError(f"{name} must be one of {', '.join(map(repr, allowed))}, got {value!r}")
