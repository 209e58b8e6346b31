"""Input checks that run on concrete host values, before anything is traced.

Every check raises ``ValueError`` naming the field and the allowed range, so a bad
number never turns into a silent NaN deep inside a compiled scan.
"""

from __future__ import annotations

import numbers

import jax
import numpy as np


def is_concrete(*values) -> bool:
    """True when every value is a host number/array (not a tracer or a pytree sentinel)."""
    for v in values:
        if isinstance(v, jax.core.Tracer):
            return False
        if isinstance(v, (np.ndarray, jax.Array, numbers.Number)):
            continue
        if isinstance(v, (list, tuple)) and all(isinstance(e, numbers.Number) for e in np.ravel(np.asarray(v, dtype=object))):
            continue
        return False
    return True


def as_float_array(name: str, value, shape: tuple | None = None) -> np.ndarray:
    """Converts ``value`` to a float64 numpy array, checking it is finite and of ``shape``."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric, got {value!r}") from exc
    if shape is not None and arr.shape != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (no NaN or inf), got {arr}")
    return arr


def format_range(lo=None, hi=None, *, lo_open=False, hi_open=False, unit: str = "") -> str:
    """``[lo, hi] unit`` with ``(``/``)`` at open ends; None or an infinite end prints as inf."""
    lo_s = "-inf" if lo is None or lo == -np.inf else f"{lo:g}"
    hi_s = "inf" if hi is None or hi == np.inf else f"{hi:g}"
    return f"{'(' if lo_open else '['}{lo_s}, {hi_s}{')' if hi_open else ']'}" + (f" {unit}" if unit else "")


def check_range(name: str, arr, lo=None, hi=None, *, lo_open=False, hi_open=False, unit: str = "") -> None:
    """Checks ``lo <= arr <= hi`` elementwise (open ends where asked; NaN always fails).

    The error names the field, the first bad value (and its index for arrays) and the
    allowed range with its unit.
    """
    arr = np.asarray(arr, np.float64)
    bad = np.isnan(arr)
    if lo is not None:
        bad |= (arr <= lo) if lo_open else (arr < lo)
    if hi is not None:
        bad |= (arr >= hi) if hi_open else (arr > hi)
    if np.any(bad):
        first = np.unravel_index(int(np.argmax(bad)), arr.shape) if arr.ndim else ()
        where = f" (at index {tuple(int(i) for i in first)})" if arr.size > 1 else ""
        allowed = format_range(lo, hi, lo_open=lo_open, hi_open=hi_open, unit=unit)
        raise ValueError(f"{name} = {float(arr[first]):g} is outside its allowed range {allowed}{where}")


def check_within_limits(name: str, theta, lower, upper, tol: float = 1e-9) -> None:
    """Checks joint angles ``theta (..., J)`` against limits ``lower, upper (J,)``."""
    theta = np.asarray(theta, dtype=np.float64)
    if not np.all(np.isfinite(theta)):
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    below = theta < np.asarray(lower) - tol
    above = theta > np.asarray(upper) + tol
    if np.any(below | above):
        idx = np.argwhere(below | above)[0]
        j = int(idx[-1])
        raise ValueError(
            f"{name}: joint {j + 1} angle {theta[tuple(idx)]:.6g} rad is outside its limits "
            f"[{float(np.asarray(lower)[j]):.6g}, {float(np.asarray(upper)[j]):.6g}] rad"
        )


def check_positive(name: str, value) -> float:
    """A finite strictly positive scalar."""
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a positive number, got {value!r}") from exc
    if not np.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return v


def check_positive_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (numbers.Integral, np.integer)):
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if int(value) <= 0:
        raise ValueError(f"{name} must be a positive integer (>= 1), got {value!r}")
    return int(value)


def check_nonnegative_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (numbers.Integral, np.integer)) or int(value) < 0:
        raise ValueError(f"{name} must be an integer >= 0, got {value!r}")
    return int(value)
