"""Element-wise maths that XLA vectorises on CPU: float32 polynomials for the trigonometric
functions, small-angle Taylor polynomials, and a sorting network.

On CPU, XLA evaluates ``sin``, ``cos``, ``arctan2`` and ``arccos`` by calling scalar library
routines, one call per element, which no loop vectorises. The float32 versions here are
polynomials (Cephes' minimax coefficients, within a few float32 ulps of the library) written
as multiply-adds, which fuse into vectorised loops; other dtypes call the ``jnp`` functions.
The sorting network sorts a short list of arrays element-wise with ``minimum``/``maximum``
(no sort op). Layer 1: imports nothing of jaxfdi.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import jax
import jax.numpy as jnp
import numpy as np

_HALF_PI = np.pi / 2


def _poly(z, coeffs):
    """Horner's scheme: ``coeffs[0] z^(k-1) + ... + coeffs[-1]``."""
    out = coeffs[0]
    for c in coeffs[1:]:
        out = out * z + c
    return out


def sincos(t: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(sin t, cos t)`` of an angle array ``t (...)`` in rad, each of ``t``'s shape.

    float32: Cody-Waite reduction to ``[-pi/4, pi/4]`` and minimax polynomials; other dtypes:
    ``jnp.sin``, ``jnp.cos``.
    """
    if t.dtype != jnp.float32:
        return jnp.sin(t), jnp.cos(t)
    f = np.float32
    k = jnp.round(t * f(2 / np.pi))
    r = ((t - k * f(1.5703125)) - k * f(4.837512969970703125e-4)) - k * f(7.54978995489188216e-8)
    z = r * r
    s = r + r * z * _poly(z, [f(-1.9515295891e-4), f(8.3321608736e-3), f(-1.6666654611e-1)])
    c = 1 - f(0.5) * z + z * z * _poly(z, [f(2.443315711809948e-5), f(-1.388731625493765e-3), f(4.166664568298827e-2)])
    q = k.astype(jnp.int32) & 3
    sin = jnp.where(q == 0, s, jnp.where(q == 1, c, jnp.where(q == 2, -s, -c)))
    cos = jnp.where(q == 0, c, jnp.where(q == 1, -s, jnp.where(q == 2, -c, s)))
    return sin, cos


def atan2(y: jax.Array, x: jax.Array) -> jax.Array:
    """``arctan2(y, x)`` in rad, ``(...)`` broadcast, with the signed zeros of ``jnp.arctan2``.

    float32: a polynomial on ``[0, tan(pi/8)]`` after octant reduction; other dtypes:
    ``jnp.arctan2``.
    """
    if y.dtype != jnp.float32:
        return jnp.arctan2(y, x)
    f = np.float32
    ax, ay = jnp.abs(x), jnp.abs(y)
    a = jnp.minimum(ax, ay) / jnp.maximum(jnp.maximum(ax, ay), f(np.finfo(np.float32).tiny))
    big = a > f(np.sqrt(2) - 1)
    a = jnp.where(big, (a - 1) / (a + 1), a)
    z = a * a
    r = a + a * z * _poly(z, [f(8.05374449538e-2), f(-1.38776856032e-1), f(1.99777106478e-1), f(-3.33329491539e-1)])
    r = jnp.where(big, r + f(np.pi / 4), r)
    r = jnp.where(ay > ax, f(_HALF_PI) - r, r)
    r = jnp.where(x < 0, f(np.pi) - r, r)
    return jnp.where(jnp.signbit(y), -r, r)


def acos(x: jax.Array) -> jax.Array:
    """``arccos x`` in rad for ``x (...)`` in ``[-1, 1]``.

    float32: the arcsine polynomial (its half-angle form above 1/2); other dtypes:
    ``jnp.arccos``.
    """
    if x.dtype != jnp.float32:
        return jnp.arccos(x)
    f = np.float32
    ax = jnp.abs(x)
    big = ax > f(0.5)
    z = jnp.where(big, f(0.5) * (1 - ax), ax * ax)
    s = jnp.where(big, jnp.sqrt(z), ax)
    asn = s + s * z * _poly(z, [f(4.2163199048e-2), f(2.4181311049e-2), f(4.5470025998e-2), f(7.4953002686e-2), f(1.6666752422e-1)])
    r = jnp.where(big, 2 * asn, f(_HALF_PI) - asn)
    return jnp.where(x < 0, f(np.pi) - r, r)


def sqrt0(x: jax.Array) -> jax.Array:
    """``sqrt x`` of ``x (...)``, 0 at and below 0 with a zero (finite) derivative there."""
    ok = x > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, x, 1.0)), 0.0)


def cos_sin_small(d: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(cos d, sin d)`` of a small angle ``d (...)`` in rad by Taylor polynomials, a few
    multiply-adds instead of two library calls: to the rounding of ``d``'s dtype for
    ``|d| <= 0.2`` rad. Degree 10 and 11 in float64 (the next terms are below 1e-17), 6 and 7
    in float32 (below 7e-11, three orders under its 6e-8 rounding)."""
    d2 = d * d
    if jnp.asarray(d).dtype == jnp.float32:
        s = d * (1 - d2 / 6 * (1 - d2 / 20 * (1 - d2 / 42)))
        c = 1 - d2 / 2 * (1 - d2 / 12 * (1 - d2 / 30))
        return c, s
    s = d * (1 - d2 / 6 * (1 - d2 / 20 * (1 - d2 / 42 * (1 - d2 / 72 * (1 - d2 / 110)))))
    c = 1 - d2 / 2 * (1 - d2 / 12 * (1 - d2 / 30 * (1 - d2 / 56 * (1 - d2 / 90))))
    return c, s


# ----------------------------------------------------------------------------- sorting network


def _batcher_merge(lo: int, hi: int, r: int) -> Iterator[tuple[int, int]]:
    step = r * 2
    if step < hi - lo:
        yield from _batcher_merge(lo, hi, step)
        yield from _batcher_merge(lo + r, hi, step)
        yield from ((i, i + r) for i in range(lo + r, hi - r, step))
    else:
        yield (lo, lo + r)


def _batcher_sort(lo: int, hi: int) -> Iterator[tuple[int, int]]:
    if hi - lo >= 1:
        mid = lo + (hi - lo) // 2
        yield from _batcher_sort(lo, mid)
        yield from _batcher_sort(mid + 1, hi)
        yield from _batcher_merge(lo, hi, 1)


def sorting_network(n: int) -> tuple[tuple[int, int], ...]:
    """The comparators ``(i, j)``, ``i < j``, of Batcher's odd-even merge sort for ``n`` inputs
    (the network of the next power of two, pruned to the first ``n``; a comparator repeating
    the one before it, a no-op, dropped). Static: plain Python ints."""
    size = 1
    while size < n:
        size *= 2
    net = [(i, j) for i, j in _batcher_sort(0, size - 1) if j < n]
    return tuple(c for k, c in enumerate(net) if k == 0 or c != net[k - 1])


def sort_values(values: Sequence[jax.Array]) -> list[jax.Array]:
    """``values`` (a short sequence of equally shaped arrays) sorted ascending element-wise by
    :func:`sorting_network`: ``out[0] <= out[1] <= ...`` at every index, without a sort op."""
    v = list(values)
    for i, j in sorting_network(len(v)):
        v[i], v[j] = jnp.minimum(v[i], v[j]), jnp.maximum(v[i], v[j])
    return v
