"""Geometry of the planar chain shared by the kinematics solvers and the fault zones: tip and
joint positions as complex numbers, zero-safe complex helpers, the 2 pi wrap of an angle into
its limits, the candidate families grouped by interior joints, the rounding tolerances, and
the result type of the nearest-point solvers.
"""

from __future__ import annotations

import dataclasses
import itertools

import jax
import jax.numpy as jnp
import numpy as np

TWO_PI = 2 * np.pi

MAX_JOINTS = 3

FAR = 1e8  # m; beyond it the problem is solved scaled down (squares of 1e30 overflow float32)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class NearestResult:
    """The nearest reachable tip point.

    Attributes:
      point:     (..., 2) nearest reachable tip point in m, ``forward_kinematics(arm, theta)``.
      theta:     (..., J) joint angles reaching it in rad (blocked joints at ``theta0``,
                 free joints within their limits).
      distance:  (...,) ``|point - target|`` in m (0 up to rounding when reachable).
      reachable: (...,) bool, the target itself is reachable.
    """

    point: jax.Array
    theta: jax.Array
    distance: jax.Array
    reachable: jax.Array


def with_fixed_joints(blocked: jax.Array, theta0: jax.Array, lo: jax.Array, hi: jax.Array) -> tuple[jax.Array, jax.Array]:
    """A joint whose limits coincide (``lower == upper``) cannot move: it is blocked at that
    angle, whatever the lock says.

    Args: ``blocked (..., J)`` bool, ``theta0 (..., J)`` rad, ``lo, hi (J,)`` joint limits in rad.
    Returns ``(blocked, theta0)`` broadcast to the shape of both, ``(..., J)``."""
    shape = jnp.broadcast_shapes(jnp.shape(blocked), jnp.shape(theta0))
    fixed = jnp.broadcast_to(hi <= lo, shape)
    return jnp.broadcast_to(blocked, shape) | fixed, jnp.where(fixed, jnp.broadcast_to(lo, shape), jnp.broadcast_to(theta0, shape))


def cis(t: jax.Array) -> jax.Array:
    """``e^{i t}`` (complex, the shape of ``t``) of an angle array ``t`` in rad."""
    return jax.lax.complex(jnp.cos(t), jnp.sin(t))


def real_to_complex(x: jax.Array) -> jax.Array:
    """``x + 0 i`` (complex, the shape and unit of ``x``)."""
    return jax.lax.complex(x, jnp.zeros_like(x))


def abs2(z: jax.Array) -> jax.Array:
    """``|z|^2`` of a complex array ``z (...)`` (real, the square of ``z``'s unit)."""
    return jnp.real(z) ** 2 + jnp.imag(z) ** 2


def safe_abs(z: jax.Array) -> jax.Array:
    """``|z|`` of a complex array ``z (...)`` (real, ``z``'s unit, e.g. m), with a finite
    derivative at ``z = 0`` (where it is 0)."""
    r2 = abs2(z)
    ok = r2 > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, r2, 1.0)), 0.0)


def safe_arg(z: jax.Array) -> jax.Array:
    """``arg z`` in rad, ``(-pi, pi]``, of a complex array ``z (...)``; 0 (with a finite
    derivative) at ``z = 0``."""
    x, y = jnp.real(z), jnp.imag(z)
    ok = (x * x + y * y) > 0
    return jnp.where(ok, jnp.arctan2(jnp.where(ok, y, 0.0), jnp.where(ok, x, 1.0)), 0.0)


def _safe_unit(z):
    r = safe_abs(z)
    ok = r > 0
    return jnp.where(ok, z / jnp.where(ok, r, 1.0), jnp.ones_like(z))


def safe_arccos(x: jax.Array) -> jax.Array:
    """``arccos x`` in rad of a real array ``x (...)``, clamped outside ``(-1, 1)`` (0 above,
    pi below) with a finite derivative there."""
    inside = jnp.abs(x) < 1
    return jnp.where(inside, jnp.arccos(jnp.where(inside, x, 0.0)), jnp.where(x > 0, 0.0, np.pi))


def safe_div(a: jax.Array, b: jax.Array) -> jax.Array:
    """``a / b`` (broadcast, the unit of ``a / b``), 0 where ``b == 0``."""
    ok = b != 0
    return jnp.where(ok, a / jnp.where(ok, b, 1.0), 0.0)


def tolerances(dtype) -> tuple[float, float]:
    """(angle tol in rad, distance tol per m of arm reach): rounding headroom, not physics.

    Angles may overshoot a limit by the angle tol and are then clipped; the configuration
    counts only if its tip still hits the target within the (much tighter) distance tol. The
    angle tol is ~sqrt(eps) because arccos near a fold (a singular configuration) turns an
    eps rounding into a sqrt(eps) angle, which moves the tip only by O(eps) there.
    """
    return (1e-7, 1e-10) if jnp.finfo(dtype).bits >= 64 else (1e-3, 2e-5)


def wrap(t: jax.Array, lo: jax.Array, hi: jax.Array, ref: jax.Array, tol: float) -> tuple[jax.Array, jax.Array]:
    """The 2 pi-representative of the angle ``t`` in ``[lo, hi]`` nearest ``ref`` (all in rad,
    broadcast), ``tol`` rad of overshoot clipped. Returns ``(angle, exists)``, bool ``exists``
    false where no representative lies within ``[lo - tol, hi + tol]``."""
    n_lo = jnp.ceil((lo - tol - t) / TWO_PI)
    n_hi = jnp.floor((hi + tol - t) / TWO_PI)
    n = jnp.clip(jnp.round((ref - t) / TWO_PI), n_lo, n_hi)
    return jnp.clip(t + TWO_PI * n, lo, hi), n_lo <= n_hi


_INV_TWO_PI = 1 / TWO_PI


def wrap_clip(t: jax.Array, lo, hi, ref, tol: float) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """:func:`wrap` (by a multiplication with ``1 / 2 pi``) that also says whether the value was
    clipped to ``lo`` or to ``hi``; ``lo, hi, ref`` (rad) broadcast to ``t``'s shape.
    Returns ``(angle, exists, at_lo, at_hi)``, each of ``t``'s shape."""
    lo, hi, ref = (jnp.broadcast_to(v, t.shape) for v in (lo, hi, ref))
    n_lo = jnp.ceil((lo - tol - t) * _INV_TWO_PI)
    n_hi = jnp.floor((hi + tol - t) * _INV_TWO_PI)
    n = jnp.clip(jnp.round((ref - t) * _INV_TWO_PI), n_lo, n_hi)
    raw = t + TWO_PI * n
    return jnp.clip(raw, lo, hi), n_lo <= n_hi, raw < lo, raw > hi


def link_chain(lengths: jax.Array, th: list, a: int, b: int) -> jax.Array:
    """Vector (complex, m) from joint ``a`` to joint ``b`` (``b = J``: the tip), in the frame of
    link ``a``; ``lengths (J,)`` m, ``th`` a list of J angle arrays in rad.

    Uses only ``th[a+1 .. b-1]`` (static indices), so unknown angles elsewhere do not matter.
    """
    z = real_to_complex(lengths[a])
    ang = jnp.zeros_like(lengths[a])
    for j in range(a + 1, b):
        ang = ang + th[j]
        z = z + lengths[j] * cis(ang)
    return z


def joint_base(lengths: jax.Array, th: list, a: int) -> tuple[jax.Array, jax.Array]:
    """Position of joint ``a`` (complex, m) and ``phi_{a-1} = th[0] + .. + th[a-1]`` (rad);
    ``lengths (J,)`` m, ``th`` a list of J angle arrays in rad (only ``th[:a]`` used)."""
    zero = jnp.zeros_like(lengths[0])
    p = real_to_complex(zero)
    phi = zero
    for j in range(a):
        phi = phi + th[j]
        p = p + lengths[j] * cis(phi)
    return p, phi


def tip_point(lengths: jax.Array, theta: jax.Array) -> jax.Array:
    """Tip position as complex (m) of joint angles ``theta (..., J)`` in rad -> ``(...)``;
    ``lengths (J,)`` in m."""
    phi = jnp.cumsum(theta, axis=-1)
    return jnp.sum(jnp.broadcast_to(lengths, phi.shape) * cis(phi), axis=-1)


def joint_groups(n: int) -> list[tuple[tuple[int, ...], np.ndarray, np.ndarray]]:
    """Static enumeration of the candidate families, grouped by the set of interior joints.

    For each interior set ``I`` (a tuple), ``combos (K, n)`` holds per joint 0 = at A (the
    lower limit, or theta0 if blocked), 1 = at B (upper limit), 2 = interior, and
    ``folds (K, max(|I| - 1, 0))`` a sign per interior joint after the first (+1: its outer
    chain straight along the line, -1: folded back). Grouping keeps the traced graph small:
    the K members of a group are one vectorised computation.
    """
    out = []
    for interior in itertools.chain.from_iterable(itertools.combinations(range(n), k) for k in range(n + 1)):
        rest = [i for i in range(n) if i not in interior]
        combos, folds = [], []
        for ab in itertools.product((0, 1), repeat=len(rest)):
            for f in itertools.product((1, -1), repeat=max(len(interior) - 1, 0)):
                row = [2] * n
                for i, v in zip(rest, ab):
                    row[i] = v
                combos.append(row)
                folds.append(f)
        out.append((interior, np.asarray(combos, np.int32), np.asarray(folds, np.float64).reshape(len(combos), -1)))
    return out


def group_chain(lengths, lo, hi, blocked, theta0, ref, tol, interior, combos, folds) -> tuple:
    """Fills every joint of a group's K members except the first interior joint.

    Args: ``lengths, lo, hi (J,)`` (m, rad), ``blocked, theta0, ref (J,)`` (bool, rad),
    ``tol`` rad, and one group ``(interior, combos, folds)`` of :func:`joint_groups`.
    Returns (theta list of J (K,) arrays in rad, valid (K,) bool, p_i1, phi_{i1-1}, w_i1),
    each (K,) (``None`` for a group with no interior joint), where ``p_i1`` is the first
    interior joint's position (complex, m), ``phi_{i1-1}`` the absolute angle of the link
    before it (rad) and ``w_i1`` the vector from that joint to the tip in its link frame
    (complex, m).
    """
    n = combos.shape[1]
    K = combos.shape[0]
    a_val = jnp.where(blocked, theta0, lo)
    b_val = jnp.where(blocked, theta0, hi)
    zero = jnp.zeros((K,), lo.dtype)
    th = [zero if i in interior else jnp.where(combos[:, i] == 0, a_val[i], b_val[i]) for i in range(n)]
    valid = jnp.ones((K,), bool)
    for i in range(n):
        if i in interior:
            valid = valid & ~blocked[i]
        else:  # a blocked joint is only ever "at A = theta0"
            valid = valid & ((combos[:, i] == 0) | ~blocked[i])
    if not interior:
        return th, valid, None, None, None
    w = link_chain(lengths, th, interior[-1], n)
    for m in range(len(interior) - 1, 0, -1):
        a, b = interior[m - 1], interior[m]
        u = link_chain(lengths, th, a, b)
        c = sum((th[j] for j in range(a + 1, b)), zero)
        s = jnp.asarray(folds[:, m - 1], lo.dtype)
        # joint b puts its outer chain along u (s = +1) or against it (s = -1)
        ang = safe_arg(u * jnp.conj(w)) - c + jnp.where(s > 0, 0.0, np.pi)
        ang, ok = wrap(ang, lo[b], hi[b], ref[b], tol)
        th[b] = ang
        valid = valid & ok
        w = u + s * safe_abs(w) * _safe_unit(u)
    p, phi = joint_base(lengths, th, interior[0])
    shape = (K,)
    return th, valid, jnp.broadcast_to(p, shape), jnp.broadcast_to(phi, shape), jnp.broadcast_to(w, shape)
