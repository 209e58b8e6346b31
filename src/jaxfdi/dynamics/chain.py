"""Rigid-body dynamics of the planar chain in closed form: ``M(theta) a + h(theta, omega) = tau``.

Derivation (absolute angles ``phi_a = theta_1 + ... + theta_a``, rates ``Phi_a``). The centre
of mass of link ``i`` is at ``sum_{a<i} l_a e(phi_a) + c_i e(phi_i)`` with ``e = (cos, sin)``, so
with ``r_ia = l_a`` (``a < i``), ``r_ii = c_i``:

- kinetic energy ``T = 1/2 sum_ab W_ab cos(phi_a - phi_b) Phi_a Phi_b + 1/2 sum_a I_a Phi_a^2``
  with ``W_ab = sum_{i >= max(a, b)} m_i r_ia r_ib``: ``W_ab = l_a G_b`` for ``a < b`` and
  ``W_aa = m_a c_a^2 + l_a^2 sum_{i>a} m_i``, where ``G_a = m_a c_a + l_a sum_{i>a} m_i`` (kg m);
- potential energy ``V = g sum_a G_a sin(phi_a)``;
- Lagrange's equations in ``phi`` have no Coriolis term, only centrifugal ones:
  ``h^phi_a = sum_b W_ab sin(phi_a - phi_b) Phi_b^2 + g G_a cos(phi_a)``;
- back to relative angles (``phi = S theta``, ``S`` lower-triangular ones):
  ``M = S^T M^phi S + diag(armature)`` and ``h = S^T h^phi``, i.e. suffix sums over links.

Everything is written element-wise on per-joint components (tuples of arrays of the batch
shape) with loops over joints unrolled at trace time: for J = 3 it is a handful of cosines and
a few dozen multiply-adds, which fuse into one vectorised loop under ``vmap``, where tiny
``(3, 3)`` matrix products or ``jnp.linalg`` calls would not. The linear solve is an
``L D L^T`` factorisation written out the same way. The mass matrix includes the armature.

Locked joints (brakes) are a traced boolean mask: their rows and columns of ``M`` become
identity rows and their right-hand side 0, so one compiled program serves every lock pattern
and the free joints get the reduced dynamics ``M_ff a_f = tau_f - h_f``.

All public functions take ``theta, omega, tau: (..., J)`` (rad, rad/s, N m) and broadcast over
leading axes; they are jit/vmap/grad-safe in float32 and float64 (the parameters are cast to
the dtype of the state).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from numpy.typing import ArrayLike, DTypeLike

from jaxfdi.dynamics.rigid import RigidArm
from jaxfdi.fastmath import cos_sin_small
from jaxfdi.fusion import PLAIN, Layout, materialize


class ChainCoefficients(NamedTuple):
    """Configuration-independent constants of the chain, per joint (0-d arrays of one dtype).

    Attributes:
      w:        ``w[a][b] = W_ab`` (kg m^2), symmetric, J x J nested tuples.
      g:        ``G_a`` (kg m), the first mass moments of links ``a..J`` about joint ``a``.
      inertia:  link inertias about their COM, kg m^2.
      armature: reflected rotor inertias, kg m^2.
      gravity:  m/s^2.
    """

    w: tuple
    g: tuple
    inertia: tuple
    armature: tuple
    gravity: jax.Array


def float_dtype(*xs: ArrayLike) -> np.dtype:
    """The floating dtype of a computation on ``xs`` (arrays, numbers or sequences of them; at
    least float32, float64 if any is)."""
    return jnp.promote_types(jnp.result_type(*(x if hasattr(x, "dtype") else jnp.asarray(x) for x in xs)), jnp.float32)


def components(name: str, x: ArrayLike, n: int, dtype: DTypeLike | None = None) -> tuple:
    """``x (..., n)`` as a tuple of ``n`` arrays ``(...)``; the shape is checked (statically)."""
    x = jnp.asarray(x) if dtype is None else jnp.asarray(x, dtype)
    if x.ndim < 1 or x.shape[-1] != n:
        raise ValueError(f"{name} must have shape (..., {n}) (one value per joint), got {x.shape}")
    return tuple(x[..., i] for i in range(n))


def stack(cs: Sequence[ArrayLike]) -> jax.Array:
    """Inverse of ``components``: a tuple of (...)-arrays (0-d ones broadcast) -> (..., n)."""
    shape = jnp.broadcast_shapes(*(jnp.shape(c) for c in cs))
    return jnp.stack([jnp.broadcast_to(c, shape) for c in cs], axis=-1)


def coefficients(rigid: RigidArm, dtype: DTypeLike) -> ChainCoefficients:
    """The ``W``, ``G`` constants of ``rigid`` (module docstring), cast to ``dtype``."""
    n = rigid.n_joints
    cast = lambda v: tuple(jnp.asarray(v, dtype)[i] for i in range(n))
    length, mass, com = cast(rigid.lengths), cast(rigid.masses), cast(rigid.com)
    outer = [sum(mass[a + 1 :], jnp.zeros((), dtype)) for a in range(n)]  # mass beyond link a
    g = tuple(mass[a] * com[a] + length[a] * outer[a] for a in range(n))
    w = [[None] * n for _ in range(n)]
    for a in range(n):
        w[a][a] = mass[a] * com[a] * com[a] + length[a] * length[a] * outer[a]
        for b in range(a + 1, n):
            w[a][b] = w[b][a] = length[a] * g[b]
    return ChainCoefficients(tuple(tuple(r) for r in w), g, cast(rigid.inertia), cast(rigid.armature), jnp.asarray(rigid.gravity, dtype))


class Geometry(NamedTuple):
    """Trigonometry of one configuration: for ``a < b``, ``cos[a][b], sin[a][b]`` of
    ``phi_b - phi_a = theta_{a+1} + ... + theta_b``; ``cos_abs[a] = cos(phi_a)``,
    ``sin_abs[a] = sin(phi_a)``."""

    cos: tuple
    sin: tuple
    cos_abs: tuple
    sin_abs: tuple


def geometry(theta: tuple, need_sin_abs: bool = False) -> Geometry:
    """``Geometry`` of joint angles ``theta`` (tuple of J arrays, rad)."""
    n = len(theta)
    cos = [[None] * n for _ in range(n)]
    sin = [[None] * n for _ in range(n)]
    for a in range(n):
        angle = None
        for b in range(a + 1, n):
            angle = theta[b] if angle is None else angle + theta[b]
            cos[a][b], sin[a][b] = jnp.cos(angle), jnp.sin(angle)
    phi, acc = [], None
    for t in theta:
        acc = t if acc is None else acc + t
        phi.append(acc)
    sin_abs = tuple(jnp.sin(p) for p in phi) if need_sin_abs else ()
    return Geometry(tuple(map(tuple, cos)), tuple(map(tuple, sin)), tuple(jnp.cos(p) for p in phi), sin_abs)


def geometry_of_turns(turns: tuple, need_sin_abs: bool = False) -> Geometry:
    """``Geometry`` from each joint's ``(cos theta_j, sin theta_j)`` (``turns``, tuple of J
    pairs) by the angle-addition formulas: the same values as ``geometry`` to a few roundings,
    from J library cosines and sines instead of J^2 + J."""

    def compose(p, q):
        return p[0] * q[0] - p[1] * q[1], p[1] * q[0] + p[0] * q[1]

    n = len(turns)
    cos = [[None] * n for _ in range(n)]
    sin = [[None] * n for _ in range(n)]
    for a in range(n):
        r = None
        for b in range(a + 1, n):
            r = turns[b] if r is None else compose(r, turns[b])
            cos[a][b], sin[a][b] = r
    cos_abs, sin_abs, r = [], [], None
    for a in range(n):
        r = turns[a] if r is None else compose(r, turns[a])
        cos_abs.append(r[0])
        sin_abs.append(r[1])
    return Geometry(tuple(map(tuple, cos)), tuple(map(tuple, sin)), tuple(cos_abs), tuple(sin_abs) if need_sin_abs else ())


def rotate(base: Geometry, dtheta: tuple, need_sin_abs: bool = False) -> Geometry:
    """``Geometry`` of ``theta + dtheta`` from that of ``theta`` (``base``, with ``sin_abs``)
    by the angle-addition formulas, for small increments ``dtheta`` (tuple of J arrays, rad;
    see ``cos_sin_small``). Inside one sample the joints turn by ``omega dt``, a few
    hundredths of a radian: this replaces the 9 cosines and sines of every RK4 stage.
    ``sin_abs`` (which the mass matrix and bias do not read) only if ``need_sin_abs``."""

    def turn(c, s, d):
        cd, sd = cos_sin_small(d)
        return c * cd - s * sd, s * cd + c * sd

    n = len(dtheta)
    cos = [[None] * n for _ in range(n)]
    sin = [[None] * n for _ in range(n)]
    for a in range(n):
        d = None
        for b in range(a + 1, n):
            d = dtheta[b] if d is None else d + dtheta[b]
            cos[a][b], sin[a][b] = turn(base.cos[a][b], base.sin[a][b], d)
    cos_abs, sin_abs, d = [], [], None
    for a in range(n):
        d = dtheta[a] if d is None else d + dtheta[a]
        c, s = turn(base.cos_abs[a], base.sin_abs[a], d)
        cos_abs.append(c)
        sin_abs.append(s)
    return Geometry(tuple(map(tuple, cos)), tuple(map(tuple, sin)), tuple(cos_abs), tuple(sin_abs) if need_sin_abs else ())


def mass_entries(coef: ChainCoefficients, geo: Geometry) -> tuple:
    """Mass matrix in relative angles as nested tuples ``m[j][k]`` (kg m^2), armature included."""
    n = len(coef.g)
    # M^phi_ab, then suffix sums over both indices (S^T M^phi S)
    mphi = [[coef.w[a][a] + coef.inertia[a] if a == b else coef.w[a][b] * geo.cos[min(a, b)][max(a, b)] for b in range(n)] for a in range(n)]
    rows = [None] * n  # rows[j][b] = sum_{a >= j} M^phi_ab
    for j in reversed(range(n)):
        rows[j] = [mphi[j][b] if j == n - 1 else mphi[j][b] + rows[j + 1][b] for b in range(n)]
    m = [[None] * n for _ in range(n)]
    for j in range(n):
        acc = None
        for k in reversed(range(n)):
            acc = rows[j][k] if acc is None else acc + rows[j][k]
            if k >= j:
                m[j][k] = acc + coef.armature[j] if k == j else acc
    for j in range(n):
        for k in range(j):
            m[j][k] = m[k][j]
    return tuple(map(tuple, m))


def bias_entries(coef: ChainCoefficients, geo: Geometry, omega: tuple) -> tuple:
    """``h = C(theta, omega) omega + g(theta)`` (N m) as a tuple of J arrays."""
    n = len(omega)
    rate, acc = [], None  # absolute rates Phi_b
    for o in omega:
        acc = o if acc is None else acc + o
        rate.append(acc)
    sq = [r * r for r in rate]
    hphi = []
    for a in range(n):
        h = coef.gravity * coef.g[a] * geo.cos_abs[a]
        for b in range(n):
            if b < a:  # sin(phi_a - phi_b) = sin[b][a]
                h = h + coef.w[a][b] * geo.sin[b][a] * sq[b]
            elif b > a:
                h = h - coef.w[a][b] * geo.sin[a][b] * sq[b]
        hphi.append(h)
    out, acc = [None] * n, None
    for j in reversed(range(n)):
        acc = hphi[j] if acc is None else acc + hphi[j]
        out[j] = acc
    return tuple(out)


def mask_locked(m: tuple, rhs: tuple, locked: tuple | None) -> tuple[tuple, tuple]:
    """Locked rows and columns of ``m`` -> identity, their ``rhs`` -> 0 (``locked`` bools or None)."""
    if locked is None:
        return m, rhs
    n = len(rhs)
    free = [~lk for lk in locked]
    one, zero = jnp.ones((), rhs[0].dtype), jnp.zeros((), rhs[0].dtype)
    mm = [[jnp.where(free[j], m[j][k], one) if j == k else jnp.where(free[j] & free[k], m[j][k], zero) for k in range(n)] for j in range(n)]
    return tuple(map(tuple, mm)), tuple(jnp.where(free[j], rhs[j], zero) for j in range(n))


def ldl(m: tuple) -> tuple:
    """``(low, d)`` of ``m = L D L^T`` (nested tuples, no square roots)."""
    n = len(m)
    low = [[None] * n for _ in range(n)]
    d = [None] * n
    for j in range(n):
        d[j] = minus(m[j][j], (low[j][k] * low[j][k] * d[k] for k in range(j)))
        for i in range(j + 1, n):
            low[i][j] = minus(m[i][j], (low[i][k] * low[j][k] * d[k] for k in range(j))) / d[j]
    return tuple(map(tuple, low)), tuple(d)


def ldl_solve(factors: tuple, rhs: tuple) -> tuple:
    """``x`` with ``L D L^T x = rhs`` for ``factors = ldl(m)``."""
    low, d = factors
    n = len(rhs)
    y = [None] * n
    for i in range(n):
        y[i] = minus(rhs[i], (low[i][k] * y[k] for k in range(i)))
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = minus(y[i] / d[i], (low[k][i] * x[k] for k in range(i + 1, n)))
    return tuple(x)


def solve_spd(m: tuple, rhs: tuple) -> tuple:
    """``x`` with ``m x = rhs`` for symmetric positive definite ``m`` (nested tuples), by an
    ``L D L^T`` factorisation written out element-wise (no square roots)."""
    return ldl_solve(ldl(m), rhs)


def minus(start: jax.Array, terms: Iterable[jax.Array]) -> jax.Array:
    """``start - sum(terms)``, without a leading ``0 +`` (an empty ``terms`` gives ``start``)."""
    for t in terms:
        start = start - t
    return start


def accelerations(
    coef: ChainCoefficients,
    theta: tuple,
    omega: tuple,
    tau: tuple | Callable[[tuple], tuple],
    locked: tuple | None = None,
    geo: Geometry | None = None,
    layout: Layout = PLAIN,
    valid: ArrayLike = True,
) -> tuple:
    """Joint accelerations (rad/s^2) of ``M a = tau - h`` on components, locked joints held (0).

    ``tau``: J arrays (N m), or a function of ``omega`` giving them (then evaluated with the
    mass matrix). ``geo``: the ``Geometry`` of ``theta`` if known (else computed). With
    ``layout.boundaries`` the mass matrix's ``L D L^T`` factors with the right-hand side, then
    the accelerations, are each computed once for all joints (``jaxfdi.fusion.materialize`` on
    the runtime predicate ``valid``, () bool)."""
    call = functools.partial(materialize, layout, valid)
    geo = geometry(theta) if geo is None else geo

    def system(geo, omega):
        h = bias_entries(coef, geo, omega)
        drive = tau(omega) if callable(tau) else tau
        m, rhs = mask_locked(mass_entries(coef, geo), tuple(t - b for t, b in zip(drive, h)), locked)
        # the factors recompute the few mass-matrix entries they read: faster than a boundary
        # between them (docs/performance.md)
        return ldl(m), rhs

    factors, rhs = call(system, geo, omega)

    def solve(factors, rhs):
        a = ldl_solve(factors, rhs)
        if locked is None:
            return a
        return tuple(jnp.where(lk, jnp.zeros((), ai.dtype), ai) for lk, ai in zip(locked, a))

    return call(solve, factors, rhs)


def friction_entries(viscous: tuple, coulomb: tuple, width: tuple, omega: tuple) -> tuple:
    """``viscous omega + coulomb tanh(omega / width)`` (N m) on components."""
    return tuple(v * o + c * jnp.tanh(o / w) for v, c, w, o in zip(viscous, coulomb, width, omega))


def joint_params(rigid: RigidArm, names: Sequence[str], dtype: DTypeLike) -> tuple:
    """Per-joint fields ``names`` of ``rigid`` as tuples of 0-d arrays of ``dtype``."""
    n = rigid.n_joints
    return tuple(tuple(jnp.asarray(getattr(rigid, name), dtype)[i] for i in range(n)) for name in names)


def locked_components(locked: ArrayLike | None, n: int) -> tuple | None:
    """``locked (..., J)`` bools as components (None stays None)."""
    if locked is None:
        return None
    locked = jnp.asarray(locked)
    if locked.dtype != jnp.bool_:
        raise ValueError(f"locked must be a boolean array (True: joint held by its brake), got dtype {locked.dtype}")
    return components("locked", locked, n)


def mass_matrix(rigid: RigidArm, theta: ArrayLike) -> jax.Array:
    """Joint-space mass matrix ``M(theta)`` with the armature on its diagonal.

    Args:
      rigid: the arm; theta: (..., J) relative joint angles in rad.
    Returns:
      (..., J, J) in kg m^2, symmetric positive definite.
    """
    n = rigid.n_joints
    dtype = float_dtype(theta)
    th = components("theta", theta, n, dtype)
    m = mass_entries(coefficients(rigid, dtype), geometry(th))
    shape = th[0].shape
    return jnp.stack([stack(tuple(jnp.broadcast_to(e, shape) for e in row)) for row in m], axis=-2)


def bias(rigid: RigidArm, theta: ArrayLike, omega: ArrayLike) -> jax.Array:
    """Bias torques ``h = C(theta, omega) omega + g(theta)`` (Coriolis, centrifugal, gravity;
    friction excluded).

    Args:
      theta: (..., J) rad; omega: (..., J) rad/s.
    Returns:
      (..., J) in N m.
    """
    n = rigid.n_joints
    dtype = float_dtype(theta, omega)
    th, om = components("theta", theta, n, dtype), components("omega", omega, n, dtype)
    return stack(bias_entries(coefficients(rigid, dtype), geometry(th), om))


def friction(rigid: RigidArm, omega: ArrayLike) -> jax.Array:
    """Joint friction ``viscous omega + coulomb tanh(omega / coulomb_width)``.

    Args:
      omega: (..., J) rad/s.
    Returns:
      (..., J) in N m, opposing the motion when subtracted from the drive torque.
    """
    n = rigid.n_joints
    dtype = float_dtype(omega)
    om = components("omega", omega, n, dtype)
    return stack(friction_entries(*joint_params(rigid, ("viscous", "coulomb", "coulomb_width"), dtype), om))


def forward_dynamics(rigid: RigidArm, theta: ArrayLike, omega: ArrayLike, tau: ArrayLike, locked: ArrayLike | None = None) -> jax.Array:
    """Joint accelerations of ``M(theta) a = tau - h(theta, omega)`` (friction excluded; pass
    ``tau - friction(rigid, omega)`` to include it).

    Args:
      theta: (..., J) rad; omega: (..., J) rad/s; tau: (..., J) joint torques in N m.
      locked: optional (..., J) bools (traced, not static): locked joints are held (their
        acceleration is 0) and the free ones follow ``M_ff a_f = tau_f - h_f``.
    Returns:
      (..., J) in rad/s^2.
    """
    n = rigid.n_joints
    dtype = float_dtype(theta, omega, tau)
    th, om, tq = (components(k, v, n, dtype) for k, v in (("theta", theta), ("omega", omega), ("tau", tau)))
    return stack(accelerations(coefficients(rigid, dtype), th, om, tq, locked_components(locked, n)))


def brake_torque(rigid: RigidArm, theta: ArrayLike, omega: ArrayLike, tau: ArrayLike, locked: ArrayLike) -> jax.Array:
    """Torque each brake supplies to hold its joint: ``M a + h - tau`` on the locked rows (with
    ``a`` from ``forward_dynamics``), 0 on free joints. Friction excluded, as there.

    Args:
      theta, omega, tau: (..., J) in rad, rad/s, N m; locked: (..., J) bools.
    Returns:
      (..., J) in N m.
    """
    n = rigid.n_joints
    dtype = float_dtype(theta, omega, tau)
    th, om, tq = (components(k, v, n, dtype) for k, v in (("theta", theta), ("omega", omega), ("tau", tau)))
    lk = locked_components(locked, n)
    if lk is None:
        raise ValueError("brake_torque needs locked (a (..., J) boolean array)")
    coef = coefficients(rigid, dtype)
    geo = geometry(th)
    m = mass_entries(coef, geo)
    h = bias_entries(coef, geo, om)
    mm, rhs = mask_locked(m, tuple(t - b for t, b in zip(tq, h)), lk)
    a = tuple(jnp.where(lk[j], jnp.zeros((), dtype), x) for j, x in enumerate(solve_spd(mm, rhs)))
    out = tuple(jnp.where(lk[j], sum((m[j][k] * a[k] for k in range(n)), h[j] - tq[j]), jnp.zeros((), dtype)) for j in range(n))
    return stack(out)


def energy(rigid: RigidArm, theta: ArrayLike, omega: ArrayLike) -> jax.Array:
    """Total energy ``1/2 omega^T M omega + g sum_a G_a sin(phi_a)`` (J), potential 0 with
    every link horizontal; the rotor energy ``1/2 armature omega^2`` is included.

    Args:
      theta: (..., J) rad; omega: (..., J) rad/s.
    Returns:
      (...) in joules.
    """
    n = rigid.n_joints
    dtype = float_dtype(theta, omega)
    th, om = components("theta", theta, n, dtype), components("omega", omega, n, dtype)
    coef = coefficients(rigid, dtype)
    geo = geometry(th, need_sin_abs=True)
    m = mass_entries(coef, geo)
    kinetic = 0.5 * sum(m[j][k] * om[j] * om[k] for j in range(n) for k in range(n))
    potential = coef.gravity * sum(coef.g[a] * geo.sin_abs[a] for a in range(n))
    return jnp.broadcast_to(kinetic + potential, th[0].shape)
