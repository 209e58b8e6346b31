"""Complex numbers as ``(x, y)`` pairs of real arrays, for the element-wise 3-joint solver.

XLA on CPU vectorises real element-wise arithmetic over a batch but not complex arithmetic or
library calls, so the solver of :mod:`jaxfdi.kinematics.arm3` keeps a complex number as a
tuple of two real arrays of the batch shape, in m for positions and unitless for rotations;
angles go through :mod:`jaxfdi.fastmath`.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp

from jaxfdi.fastmath import atan2, sincos, sqrt0

Pair = tuple  # (x, y): two real arrays of one shape (or broadcastable), the real and imaginary parts


def r2(z: Pair) -> jax.Array:
    """``|z|^2`` of a pair ``z`` (the square of its unit, e.g. m^2), ``z``'s shape."""
    return z[0] * z[0] + z[1] * z[1]


def norm(z: Pair) -> jax.Array:
    """``|z|`` of a pair ``z`` (its unit, e.g. m), with a zero derivative at 0."""
    return sqrt0(r2(z))


def arg(z: Pair) -> jax.Array:
    """``arg z`` in rad, ``(-pi, pi]``, of a pair ``z``; 0 at ``z = 0`` (like
    :func:`~jaxfdi.kinematics.geometry.safe_arg`)."""
    ok = r2(z) > 0
    return jnp.where(ok, atan2(jnp.where(ok, z[1], 0.0), jnp.where(ok, z[0], 1.0)), 0.0)


def mul(a: Pair, b: Pair) -> Pair:
    """The product ``a b`` of two pairs (broadcast; the product of their units)."""
    return (a[0] * b[0] - a[1] * b[1], a[0] * b[1] + a[1] * b[0])


def mul_conj(a: Pair, b: Pair) -> Pair:
    """``a conj(b)`` of two pairs (broadcast; the product of their units)."""
    return (a[0] * b[0] + a[1] * b[1], a[1] * b[0] - a[0] * b[1])


def sub(a: Pair, b: Pair) -> Pair:
    """``a - b`` of two pairs (broadcast, one unit)."""
    return (a[0] - b[0], a[1] - b[1])


def sel(c: jax.Array, a: Pair, b: Pair) -> Pair:
    """``a`` where the bool array ``c`` holds, else ``b`` (broadcast), component-wise."""
    return (jnp.where(c, a[0], b[0]), jnp.where(c, a[1], b[1]))


def cis_xy(t: jax.Array) -> Pair:
    """``e^{i t} = (cos t, sin t)`` of an angle array ``t`` in rad (float32 by polynomials,
    :func:`jaxfdi.fastmath.sincos`), each of ``t``'s shape."""
    s, c = sincos(t)
    return (c, s)


def stack_pairs(pairs: Sequence[Pair]) -> Pair:
    """``K`` pairs of shape ``(...)`` as one pair of shape ``(K, ...)``."""
    return (jnp.stack([z[0] for z in pairs]), jnp.stack([z[1] for z in pairs]))


def row(z: Pair) -> Pair:
    """A pair of shape ``(...)`` as one row, ``(1, ...)``."""
    return (z[0][None], z[1][None])
