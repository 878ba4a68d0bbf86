"""Checks of scalar settings: positive, in a range, one of a few choices (the rules of the
settings records, `rbmtransfer._config`, call them).

Tracers (a setting passed through `jax.jit`) are returned unchecked.
"""
from __future__ import annotations

import difflib
import numbers
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer._checks.arrays import _is_concrete


def check_positive(name: str, value, *, integer: bool = False):
    """Checks that a scalar setting is positive and finite (and an integer if asked); returns it.

    Accepts Python and NumPy scalars (and 0-d arrays for non-integer settings); rejects bools,
    NaN and inf. A tracer (a setting passed through `jax.jit`) is returned unchecked.

    >>> check_positive("n_hidden", 80, integer=True)
    80
    """
    if isinstance(value, jax.core.Tracer):
        return value
    if integer:
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    elif isinstance(value, (bool, np.bool_)) or not (
            isinstance(value, numbers.Real)
            or (hasattr(value, "dtype") and np.ndim(value) == 0
                and (jnp.issubdtype(value.dtype, jnp.integer)
                     or jnp.issubdtype(value.dtype, jnp.floating)))):
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    if not value > 0 or not np.isfinite(float(value)):
        raise ValueError(f"{name} must be positive and finite, got {value!r}")
    return value


def check_in_range(name: str, value, low: float, high: float | None = None):
    """Checks a scalar setting lies in `[low, high]` (`high=None`: no upper bound).

    Tracers (a setting passed through `jax.jit`) are returned unchecked.
    """
    if not _is_concrete(value):
        return value
    if isinstance(value, (bool, np.bool_)) or not (
            isinstance(value, numbers.Real) or (hasattr(value, "dtype") and np.ndim(value) == 0)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    v = float(value)
    want = f"in [{low:g}, {high:g}]" if high is not None else f">= {low:g} and finite"
    if not np.isfinite(v) or v < low or (high is not None and v > high):
        raise ValueError(f"{name} must be {want}, got {value!r}")
    return value


def check_nonnegative_int(name: str, value) -> int:
    """Checks an integer setting is >= 0; returns it."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
    return value


def check_choice(name: str, value, choices: Sequence[str]):
    """Checks that `value` is one of `choices`; the error lists them.

    >>> check_choice("preset", "paper", ("paper", "gymnasium"))
    'paper'
    """
    choices = tuple(choices)
    if value not in choices:
        close = (difflib.get_close_matches(value, [str(c) for c in choices], n=1)
                 if isinstance(value, str) else [])
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(f"unknown {name} {value!r}; expected one of "
                         f"{', '.join(map(repr, choices))}{hint}")
    return value
