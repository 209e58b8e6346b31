"""Input checks that run on concrete host values, before anything is traced.

Every check raises ``ValueError`` naming the field and the allowed range, so a bad
number never turns into a silent NaN deep inside a compiled scan.
"""

from __future__ import annotations

import dataclasses
import numbers
import os

import jax
import jax.numpy as jnp
import numpy as np


def is_concrete(*values) -> bool:
    """True when every value is a host value to check (a number, an array, or a list of
    them, strings included so that they are refused), not a tracer or a pytree sentinel."""
    for v in values:
        if isinstance(v, jax.core.Tracer):
            return False
        if isinstance(v, (np.ndarray, jax.Array, numbers.Number, str)):
            continue
        if isinstance(v, (list, tuple)):
            items = np.ravel(np.asarray(v, dtype=object))
            if all(isinstance(e, (numbers.Number, str, bytes)) for e in items):
                continue
        return False
    return True


def numeric_array(name: str, value) -> np.ndarray:
    """``value`` as a real numpy array; strings, complex numbers and other objects are refused
    (converting them would drop an imaginary part or raise deep inside numpy)."""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric, got {value!r}") from exc
    if raw.dtype.kind == "c":
        raise ValueError(f"{name} must be real, got complex values {value!r}")
    if raw.dtype.kind not in "biuf":
        raise ValueError(f"{name} must be numeric, got {value!r} ({raw.dtype})")
    return raw


def as_float_array(name: str, value, shape: tuple | None = None) -> np.ndarray:
    """Converts ``value`` to a float64 numpy array, checking it is real, finite and of ``shape``."""
    arr = numeric_array(name, value).astype(np.float64)
    if shape is not None and arr.shape != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (no NaN or inf), got {arr}")
    return arr


SEED_LIMIT = 2**32


def check_seed(name: str, value) -> np.ndarray:
    """Integer seeds in ``[0, 2**32)`` (scalar or array), as uint32. Floats are refused, even
    whole ones: a NaN or 1.5 would otherwise become another seed without a word."""
    arr = numeric_array(name, value)
    if arr.dtype.kind not in "iu" or arr.dtype == bool:
        raise ValueError(f"{name} must be an integer in [0, 2**32), got {value!r}")
    wide = arr.astype(object) if arr.dtype.kind == "u" else arr.astype(np.int64)
    if arr.size and (np.min(wide) < 0 or np.max(wide) >= SEED_LIMIT):
        raise ValueError(f"{name} must be an integer in [0, 2**32), got {value!r}")
    return arr.astype(np.uint32)


def headroom(dtype) -> float:
    """Rounding headroom of comparisons with limits for values of ``dtype``: a float32 angle
    of exactly pi/2 is at its limit, not beyond it."""
    dtype = np.dtype(dtype)
    return 4 * float(np.finfo(dtype).eps) if dtype.kind == "f" else 1e-9


def format_range(lo=None, hi=None, *, lo_open=False, hi_open=False, unit: str = "") -> str:
    """``[lo, hi] unit`` with ``(``/``)`` at open ends; a missing bound prints as an open inf."""
    lo_s = "-inf" if lo is None or lo == -np.inf else f"{lo:g}"
    hi_s = "inf" if hi is None or hi == np.inf else f"{hi:g}"
    left = "(" if lo_open or lo is None else "["  # no bound: the infinite end is not a value
    right = ")" if hi_open or hi is None else "]"
    return f"{left}{lo_s}, {hi_s}{right}" + (f" {unit}" if unit else "")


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


def check_within_limits(name: str, theta, lower, upper, tol: float | None = None) -> None:
    """Checks joint angles ``theta (..., J)`` against limits ``lower, upper (J,)``, allowing
    ``tol`` rad plus the rounding headroom of ``theta``'s dtype (relative to the limit)."""
    dtype = np.asarray(theta).dtype
    theta = np.asarray(theta, dtype=np.float64)
    if not np.all(np.isfinite(theta)):
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    lower, upper = np.asarray(lower, np.float64), np.asarray(upper, np.float64)
    tol = 1e-9 if tol is None else tol
    below = theta < lower - tol - headroom(dtype) * np.maximum(1.0, np.abs(lower))
    above = theta > upper + tol + headroom(dtype) * np.maximum(1.0, np.abs(upper))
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


def physical_memory() -> int | None:
    """Bytes of physical memory of this machine (None where the OS does not say)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


def check_memory(what: str, needed: float, advice: str, share: float = 0.8) -> None:
    """Refuses, before anything is allocated, a request that needs more than ``share`` of
    this machine's memory: names what, how much it would need and what to change."""
    total = physical_memory()
    if total is not None and needed > share * total:
        raise ValueError(f"{what} needs about {needed / 2**30:.3g} GiB, more than this machine's {total / 2**30:.3g} GiB allows; {advice}")


def check_choice(name: str, value, allowed: tuple) -> str:
    """One of the names ``allowed``."""
    if not isinstance(value, str) or value not in allowed:
        raise ValueError(f"{name} must be one of {', '.join(repr(a) for a in allowed)}, got {value!r}")
    return value


def check_names(name: str, given, known: tuple, what: str) -> tuple:
    """A non-empty set of names among ``known`` (a list or a comma-separated string), as a tuple
    in ``known``'s order (so equal sets compare equal); ``what`` names one item in the message."""
    if isinstance(given, str):
        given = [g.strip() for g in given.split(",") if g.strip()]
    given = list(given)
    for g in given:
        if not isinstance(g, str) or g not in known:
            raise ValueError(f"{name}: unknown {what} {g!r}; known: {', '.join(known)}")
    if not given:
        raise ValueError(f"{name} must name at least one of {', '.join(known)}")
    return tuple(k for k in known if k in given)


# the key of a parameter field's rule in ``dataclasses.field(metadata=...)``; not ``static``:
# a field with a rule stays a data field of ``jax.tree_util.register_dataclass``
PARAM_RULE = "jaxfdi.param"


@dataclasses.dataclass(frozen=True)
class ParamRule:
    """The allowed values of one number: its range, unit, shape and meaning.

    The defaults allow any real below ``inf``. Attached to a field of a parameter dataclass by
    ``param`` and read back by ``param_rule`` / ``param_rules_of``; the sweep's factor tables
    are made of the same records.

    Attributes:
      lo, hi: lower and upper bound (``None``: no bound; ``-inf``, ``inf`` with an open end:
        any finite value on that side).
      lo_open, hi_open: the bound itself is outside the range.
      unit: the unit the bounds and values are in (``""``: dimensionless).
      per_joint: the value is (J,), one per joint; else a scalar ().
      integer: an integer ``>= lo`` (a count of samples), stored as int32.
      doc: a one-line description.
      name, group: the flat name and the ``SimParams`` field that holds it (``"controller"``,
        ...), filled in by ``jaxfdi.sim.params.param_rules`` (``""`` on a bare rule).
    """

    lo: float | None = None
    lo_open: bool = False
    hi: float | None = np.inf
    hi_open: bool = True
    unit: str = ""
    per_joint: bool = False
    integer: bool = False
    doc: str = ""
    name: str = ""
    group: str = ""

    @property
    def where(self) -> str:
        """``params.group.name``: how error messages name the field."""
        return f"params.{self.group}.{self.name}" if self.group else self.name

    @property
    def allowed(self) -> str:
        """The allowed values as text: ``(0, inf) V/rad``, or ``integer >= 1 (samples)``."""
        if self.integer:
            return f"integer >= {self.lo:g}" + (f" ({self.unit})" if self.unit else "")
        return format_range(self.lo, self.hi, lo_open=self.lo_open, hi_open=self.hi_open, unit=self.unit)

    def check_range(self, name: str, arr) -> None:
        """``check_range`` of ``arr`` against this rule's bounds (integers included: their
        bound is a range too)."""
        check_range(name, arr, self.lo, self.hi, lo_open=self.lo_open, hi_open=self.hi_open, unit=self.unit)

    def check(self, name: str, value, n_joints: int | None = None) -> np.ndarray:
        """A concrete parameter value checked against the rule (``ValueError`` naming ``name``):
        an integer () ``>= lo``, or finite floats in the range, of shape (``n_joints``,) when
        per joint. Returns it as a numpy array (int or float64)."""
        if self.integer:
            arr = numeric_array(name, value)
            if arr.shape != () or arr.dtype.kind not in "iu" or int(arr) < self.lo:
                raise ValueError(f"{name} must be an integer >= {self.lo:g}" + (f" ({self.unit})" if self.unit else "") + f", got {arr!r}")
            return arr
        arr = as_float_array(name, value)
        if self.per_joint and n_joints is not None and arr.shape != (n_joints,):
            raise ValueError(f"{name} must have shape {(n_joints,)} (one per joint), got {arr.shape}")
        self.check_range(name, arr)
        return arr


def param(
    *,
    lo: float | None = None,
    lo_open: bool = False,
    hi: float | None = np.inf,
    hi_open: bool = True,
    unit: str = "",
    per_joint: bool = False,
    integer: bool = False,
    doc: str = "",
    **field_args,
):
    """A ``dataclasses.field`` that carries a ``ParamRule`` in its metadata (under
    ``PARAM_RULE``, never ``static``: the field stays a pytree data field). ``field_args``
    (``default_factory``, ...) go to ``dataclasses.field``. An integer's bound is closed:
    ``param(lo=1, integer=True)`` is ``>= 1``."""
    rule = ParamRule(lo=lo, lo_open=lo_open and not integer, hi=hi, hi_open=hi_open, unit=unit, per_joint=per_joint, integer=integer, doc=doc)
    return dataclasses.field(metadata={PARAM_RULE: rule}, **field_args)


def param_rule(field: dataclasses.Field) -> ParamRule | None:
    """The ``ParamRule`` of a dataclass field made by ``param`` (None for other fields)."""
    return field.metadata.get(PARAM_RULE)


def param_rules_of(cls) -> dict[str, ParamRule]:
    """Field name -> ``ParamRule`` of the fields of dataclass ``cls`` that have one, in field order."""
    return {f.name: rule for f in dataclasses.fields(cls) if (rule := param_rule(f)) is not None}


def check_dtype(dtype) -> jnp.dtype:
    """float32, or float64 with ``jax_enable_x64`` on (``ValueError`` naming ``dtype``)."""
    dtype = jnp.dtype(dtype)
    if dtype not in (jnp.float32, jnp.float64):
        raise ValueError(f"dtype must be float32 or float64, got {dtype}")
    if dtype == jnp.float64 and not jax.config.jax_enable_x64:
        raise ValueError("dtype float64 needs jax.config.update('jax_enable_x64', True) before any JAX work")
    return dtype
