"""The nearest reachable point of a 3-joint arm, element-wise over arrays of targets.

The same candidates and IK sub-problems as the enumeration
(:mod:`jaxfdi.kinematics.enumeration`), written element-wise on arrays of targets (any shape,
the batch as the innermost axis): complex numbers as (x, y) pairs
(:mod:`jaxfdi.kinematics.pairs`), rotations as products of unit vectors instead of sines of
sums, an angle difference arg(a) - arg(b) instead of arg(a conj b) (the 2 pi wrap makes them
equal), every value shared between candidate families computed once, the sub-problems of a
kind stacked on a leading axis, no gathers, no (K,)-shaped inner axes. What the enumeration
under ``vmap`` spends its time on, and what this evaluation does instead:

* sine, cosine, arctangent and arccosine are scalar library calls on CPU: here float32 uses
  the polynomials of :mod:`jaxfdi.fastmath` that XLA vectorises, and most rotations need
  none at all (the law of cosines gives the elbow's, a limit's is a constant);
* every target solving the 28 sweep sub-problems that only a fault-free lock uses: here a
  block of a mixed batch gathers its fault-free targets into a smaller block first
  (:func:`~jaxfdi.kinematics.arm3_ik.compacted`);
* XLA fusing a long chain of cheap ops into each of its consumers (recomputing it in each):
  :func:`jaxfdi.fusion.keep` stores such values once.

:func:`nearest_arm3` is a composition of stages, in order: the similarity scale, the joints
at their limits, the chains between them, the two-free-joint sub-problem of the fault code,
the angles and lengths the candidates share, the candidates and the nearest of them, the IK
with two and with three free joints, and the final choice.
"""

from __future__ import annotations

import functools
import itertools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi import fusion
from jaxfdi.fastmath import atan2, sqrt0
from jaxfdi.kinematics.arm3_ik import COMPACT_MIN, compacted, first_best, ik_rows, sweep_ik
from jaxfdi.kinematics.geometry import FAR, wrap_clip
from jaxfdi.kinematics.pairs import cis_xy, mul, mul_conj, norm, r2, row, sel, stack_pairs, sub


def _similarity(lengths, target, dtol):
    """A similarity by a power of two (exact): ``s = 1`` within FAR. Returns ``scale (...)``,
    its inverse, the scaled target (pair), the scaled ``dtol`` and link lengths ``(l0, l1, l2)``."""
    dt = target.dtype
    px, py = target[0], target[1]
    big = jnp.maximum(jnp.abs(px), jnp.abs(py)) / FAR
    scale = jnp.where(big > 1, jnp.exp2(jnp.ceil(jnp.log2(jnp.maximum(big, 1.0)))), 1.0).astype(dt)
    inv = 1 / scale
    P = (px * inv, py * inv)
    dtol = dtol * inv
    lengths = tuple(lengths[i] * inv for i in range(3))
    return scale, inv, P, dtol, lengths


def _joint_ends(lo, hi, blocked, theta0, ndim):
    """Joint i "at A" (lower limit, or theta0 if blocked) and "at B" (upper limit): angles
    ``T[i] = (A, B)`` and rotations ``R[i] = (e^{iA}, e^{iB})``; also ``e^{i theta0}`` (3, ...)
    and ``e^{i lo}``, ``e^{i hi}`` (3,), as pairs."""

    def col(v):  # (3,) -> (3, 1, ...) against (3, ...)
        return v.reshape(v.shape + (1,) * ndim)

    cis_t0 = fusion.keep(*cis_xy(theta0))
    cis_lo, cis_hi = cis_xy(lo), cis_xy(hi)
    TA = jnp.where(blocked, theta0, col(lo))
    TB = jnp.where(blocked, theta0, col(hi))
    RA = sel(blocked, cis_t0, (col(cis_lo[0]), col(cis_lo[1])))
    RB = sel(blocked, cis_t0, (col(cis_hi[0]), col(cis_hi[1])))
    T = [(TA[i], TB[i]) for i in range(3)]
    R = [((RA[0][i], RA[1][i]), (RB[0][i], RB[1][i])) for i in range(3)]
    return cis_t0, cis_lo, cis_hi, T, R


def _chains(lengths, R, P):
    """Chains (in the frame of their first link) and joint positions with the joints at A/B,
    indexed by the A/B choice of each joint: ``w1[j1][j2]`` joint 1 -> tip, ``w2[j2]`` joint 2
    -> tip, ``u02[j1]`` joint 1 -> joint 3, ``d1[j0]``, ``d2[j0][j1]`` from joints 2, 3 to the
    target, and the 8 tips of every joint at a limit."""
    l0, l1, l2 = lengths
    w2 = [(l1 + l2 * R[2][j][0], l2 * R[2][j][1]) for j in (0, 1)]  # joint 2 -> tip
    w1 = [[(l0 + mul(R[1][j1], w2[j2])[0], mul(R[1][j1], w2[j2])[1]) for j2 in (0, 1)] for j1 in (0, 1)]  # joint 1 -> tip
    p1 = [(l0 * R[0][j][0], l0 * R[0][j][1]) for j in (0, 1)]  # joint 2
    u02 = [(l0 + l1 * R[1][j][0], l1 * R[1][j][1]) for j in (0, 1)]  # joint 1 -> joint 3
    p2 = [[mul(R[0][j0], u02[j1]) for j1 in (0, 1)] for j0 in (0, 1)]  # joint 3
    d1 = [sub(P, p) for p in p1]
    d2 = [[sub(P, p) for p in joints] for joints in p2]
    tips = [mul(R[0][j0], w1[j1][j2]) for j0, j1, j2 in itertools.product((0, 1), repeat=3)]
    return w1, w2, u02, d1, d2, tips


def _pair_subproblem(blocked, free, cis_t0, d1, P, lengths, one, zero):
    """The two-free-joint IK sub-problem of this target's fault code (pair a < b): the codes
    ``(code0, code1, code2, code4)`` (bool: no joint, joint 1, 2, 3 blocked), ``e^{i theta0}``
    per joint, and ``(q, u, w, u conj w)`` as pairs (m, m, m, m^2)."""
    l0, l1, l2 = lengths
    code1 = blocked[0] & free[1] & free[2]  # joints 2, 3 free
    code2 = free[0] & blocked[1] & free[2]  # joints 1, 3
    code4 = free[0] & free[1] & blocked[2]  # joints 1, 2
    code0 = free[0] & free[1] & free[2]
    c_t0 = [(cis_t0[0][i], cis_t0[1][i]) for i in range(3)]
    q_pair = sel(code1, mul_conj(d1[0], c_t0[0]), P)  # P in the frame of joint a
    u_pair = sel(code1, (l1 * one, zero), sel(code2, (l0 + l1 * c_t0[1][0], l1 * c_t0[1][1]), (l0 * one, zero)))
    w_pair = sel(code4, (l1 + l2 * c_t0[2][0], l2 * c_t0[2][1]), (l2 * one, zero))
    uw = mul_conj(u_pair, w_pair)
    return (code0, code1, code2, code4), c_t0, (q_pair, u_pair, w_pair, uw)


class _Polar(NamedTuple):
    """Angles, lengths or nonzero flags of the vectors the candidates share."""

    p: jax.Array  # the target
    uw: jax.Array | None  # u conj w of the pair sub-problem
    w1: jax.Array  # (4, ...) joint 1 -> tip, index 2 j1 + j2
    d1: jax.Array  # (2, ...) joint 2 -> target
    w2: jax.Array  # (2, ...) joint 2 -> tip
    d2: jax.Array  # (4, ...) joint 3 -> target, index 2 j0 + j1
    u02: jax.Array  # (2, ...) joint 1 -> joint 3


_PARTS = (0, 1, slice(2, 6), slice(6, 8), slice(8, 10), slice(10, 14), slice(14, 16))


def _polar(P, uw, w1, w2, d1, d2, u02, tips):
    """Every angle and length the candidates need, in one pass each: ``(angles, norms,
    nonzero)`` as :class:`_Polar` (rad, m, bool) and the 8 tip-target distances (m)."""
    vx, vy = fusion.keep(*stack_pairs([P, uw, *w1[0], *w1[1], *d1, *w2, *d2[0], *d2[1], *u02]))
    vr2 = vx * vx + vy * vy
    nz = vr2 > 0
    angles, norms, tip_d = fusion.keep(
        jnp.where(nz, atan2(jnp.where(nz, vy, 0.0), jnp.where(nz, vx, 1.0)), 0.0),
        sqrt0(vr2),
        sqrt0(jnp.stack([r2(sub(t, P)) for t in tips])),
    )
    ang = _Polar(*(angles[s] for s in _PARTS))
    nrm = _Polar(*(norms[s] for s in _PARTS))
    nzs = _Polar(*(None if s == 1 else nz[s] for s in _PARTS))
    return ang, nrm, nzs, tip_d


def _turn(a, nonzero, w):
    """arg(z conj w) for a real w, a = arg z: 0 where z or w is 0."""
    return jnp.where(nonzero & (w != 0), jnp.where(w < 0, a + np.pi, a), 0.0)


def _raw_swings(ang, nrm, nz, T, lengths, shape, dt):
    """The raw angle of every interior joint of every candidate, per joint (lists of (...)
    arrays in rad, in the order the candidates take them), and the signed lengths ``wn01``,
    ``wn02`` of the folded chains of the two-interior-joint families."""
    l0, l1, l2 = lengths
    pi = np.pi
    raw = [[], [], []]
    for j1, j2 in itertools.product((0, 1), repeat=2):  # joint 1 swings the rest towards P
        k = 2 * j1 + j2
        raw[0].append(jnp.where(nz.p & nz.w1[k], ang.p - ang.w1[k], 0.0))
    for j0, j2 in itertools.product((0, 1), repeat=2):  # joint 2 swings
        raw[1].append(jnp.where(nz.d1[j0] & nz.w2[j2], ang.d1[j0] - ang.w2[j2], 0.0) - T[0][j0])
    for j0, j1 in itertools.product((0, 1), repeat=2):  # joint 3 swings
        raw[2].append(jnp.where(nz.d2[2 * j0 + j1], ang.d2[2 * j0 + j1], 0.0) - (T[0][j0] + T[1][j1]))
    wn01 = {}
    for j2, f in itertools.product((0, 1), (1, -1)):  # joints 1, 2 interior: joint 2 folds onto link 1
        raw[1].append(jnp.where(nz.w2[j2], -ang.w2[j2], 0.0) + (0.0 if f > 0 else pi))
        wn01[j2, f] = l0 + f * nrm.w2[j2]
        raw[0].append(_turn(ang.p, nz.p, wn01[j2, f]))
    wn02 = {}
    for j1, f in itertools.product((0, 1), (1, -1)):  # joints 1, 3 interior: joint 3 folds onto u
        raw[2].append(jnp.where(nz.u02[j1], ang.u02[j1], 0.0) - T[1][j1] + (0.0 if f > 0 else pi))
        wn02[j1, f] = nrm.u02[j1] + f * l2  # the chain is wn * u / |u|
        raw[0].append(jnp.where(nz.p & (wn02[j1, f] != 0), jnp.where(wn02[j1, f] < 0, ang.p + pi, ang.p) - ang.u02[j1], 0.0))
    for j0, f in itertools.product((0, 1), (1, -1)):  # joints 2, 3 interior: joint 3 folds onto link 2
        raw[2].append(jnp.broadcast_to(jnp.asarray(0.0 if f > 0 else pi, dt), shape))
        raw[1].append(_turn(ang.d1[j0], nz.d1[j0], l1 + f * l2) - T[0][j0])
    for f1, f2 in itertools.product((1, -1), repeat=2):  # all interior: both fold
        raw[2].append(jnp.broadcast_to(jnp.asarray(0.0 if f2 > 0 else pi, dt), shape))
        raw[1].append(jnp.where(l1 + f2 * l2 < 0, pi, 0.0) + (0.0 if f1 > 0 else pi))
        raw[0].append(_turn(ang.p, nz.p, l0 + f1 * jnp.abs(l1 + f2 * l2)))
    return raw, wn01, wn02


def _at(free, i, j):
    """May joint i sit at A (j = 0) / B (j = 1)?"""
    return True if j == 0 else free[i]


def _candidates(raw, T, free, tip_d, nrm, wn01, wn02, lengths, limits, ref, ctol):
    """Every candidate ``(theta 3-tuple (rad), valid, distance (m))``, in the order of
    ``joint_groups(3)``; the raw swing angles wrapped into the limits per joint at once."""
    l0, l1, l2 = lengths
    lo, hi = limits
    wrapped = [fusion.keep(*wrap_clip(fusion.keep(jnp.stack(raw[i]))[0], lo[i], hi[i], ref[i], ctol)[:2]) for i in range(3)]
    it = [iter(range(len(raw[i]))) for i in range(3)]

    def swing(i):
        k = next(it[i])
        return wrapped[i][0][k], wrapped[i][1][k]

    cands = []
    for k, (j0, j1, j2) in enumerate(itertools.product((0, 1), repeat=3)):  # every joint at a limit
        cands.append(((T[0][j0], T[1][j1], T[2][j2]), _at(free, 0, j0) & _at(free, 1, j1) & _at(free, 2, j2), tip_d[k]))
    for j1, j2 in itertools.product((0, 1), repeat=2):
        th, ok = swing(0)
        cands.append(((th, T[1][j1], T[2][j2]), free[0] & _at(free, 1, j1) & _at(free, 2, j2) & ok, jnp.abs(nrm.p - nrm.w1[2 * j1 + j2])))
    for j0, j2 in itertools.product((0, 1), repeat=2):
        th, ok = swing(1)
        cands.append(((T[0][j0], th, T[2][j2]), free[1] & _at(free, 0, j0) & _at(free, 2, j2) & ok, jnp.abs(nrm.d1[j0] - nrm.w2[j2])))
    for j0, j1 in itertools.product((0, 1), repeat=2):
        th, ok = swing(2)
        cands.append(((T[0][j0], T[1][j1], th), free[2] & _at(free, 0, j0) & _at(free, 1, j1) & ok, jnp.abs(nrm.d2[2 * j0 + j1] - l2)))
    for j2, f in itertools.product((0, 1), (1, -1)):
        (th1, ok1), (th0, ok0) = swing(1), swing(0)
        cands.append(((th0, th1, T[2][j2]), free[0] & free[1] & _at(free, 2, j2) & ok1 & ok0, jnp.abs(nrm.p - jnp.abs(wn01[j2, f]))))
    for j1, f in itertools.product((0, 1), (1, -1)):
        (th2, ok2), (th0, ok0) = swing(2), swing(0)
        cands.append(((th0, T[1][j1], th2), free[0] & free[2] & _at(free, 1, j1) & ok2 & ok0, jnp.abs(nrm.p - jnp.abs(wn02[j1, f]))))
    for j0, f in itertools.product((0, 1), (1, -1)):
        (th2, ok2), (th1, ok1) = swing(2), swing(1)
        cands.append(((T[0][j0], th1, th2), free[1] & free[2] & _at(free, 0, j0) & ok2 & ok1, jnp.abs(nrm.d1[j0] - jnp.abs(l1 + f * l2))))
    for f1, f2 in itertools.product((1, -1), repeat=2):
        (th2, ok2), (th1, ok1), (th0, ok0) = swing(2), swing(1), swing(0)
        cands.append(((th0, th1, th2), free[0] & free[1] & free[2] & ok2 & ok1 & ok0, jnp.abs(nrm.p - jnp.abs(l0 + f1 * jnp.abs(l1 + f2 * l2)))))
    return cands


def _nearest_candidate(cands, ref, dtol, shape, dt):
    """The least candidate distance ``dmin`` (m) and the angles of the candidate reaching it;
    ties (several equally near points) go to the least joint motion from ref."""
    dmin = jnp.full(shape, jnp.inf, dt)
    for _, valid, d in cands:
        dmin = jnp.minimum(dmin, jnp.where(valid, d, jnp.inf))
    (dmin,) = fusion.keep(dmin)
    th_c = first_best([(valid & (d <= dmin + dtol), sum((th[i] - ref[i]) ** 2 for i in range(3)), th) for th, valid, d in cands])
    return dmin, th_c


def _pair_ik(codes, c_t0, pair, polar_uw, arm, theta0, ref, tol, dtol, one, zero):
    """IK, two free joints: the sub-problem of this target's fault code (pair a < b), both
    elbows. Returns ``(theta 3-tuple (rad), hit)``."""
    _, code1, code2, code4 = codes
    q_pair, u_pair, w_pair, uw = pair
    arg_uw, norm_uw = polar_uw
    lo, hi, cis_lo, cis_hi = arm
    a1 = code1  # joint a is joint 2 (else joint 1)
    b1 = code4  # joint b is joint 2 (else joint 3)

    def cis_of(c, j):
        return (c[0][j], c[1][j])

    def lim(pair_is_1, j):  # (lo, hi, e^{i lo}, e^{i hi}) of joint a or b, one row
        return (
            jnp.where(pair_is_1, lo[1], lo[j])[None],
            jnp.where(pair_is_1, hi[1], hi[j])[None],
            row(sel(pair_is_1, cis_of(cis_lo, 1), cis_of(cis_lo, j))),
            row(sel(pair_is_1, cis_of(cis_hi, 1), cis_of(cis_hi, j))),
        )

    ok_uw = norm_uw > 0
    rot_duw = (jnp.where(ok_uw, uw[0] / jnp.where(ok_uw, norm_uw, 1.0), 1.0), jnp.where(ok_uw, uw[1] / jnp.where(ok_uw, norm_uw, 1.0), 0.0))
    ta, tb, hit, motion = ik_rows(
        row(q_pair),
        row(u_pair),
        row(w_pair),
        row(rot_duw),
        arg_uw[None],
        jnp.where(code2, theta0[1], 0.0)[None],
        row(sel(code2, c_t0[1], (one, zero))),
        lim(a1, 0),
        lim(b1, 2),
        jnp.where(a1, ref[1], ref[0])[None],
        jnp.where(b1, ref[1], ref[2])[None],
        tol,
        dtol,
    )
    two_free = code1 | code2 | code4
    options = []
    for e in range(2):
        th = (
            jnp.where(code1, theta0[0], ta[e, 0]),
            jnp.where(code1, ta[e, 0], jnp.where(code4, tb[e, 0], theta0[1])),
            jnp.where(code4, theta0[2], tb[e, 0]),
        )
        options.append((two_free & hit[e, 0], motion[e, 0], th))
    th_pair = first_best(options)
    hit_pair = options[0][0] | options[1][0]
    return th_pair, hit_pair


def _sweep_stage(code0, P, norm_p, arg_p, ref, inv, consts, compact: bool):
    """IK, three free joints: joints 2, 3 at each joint-1 sweep sample; in a block of targets
    (with ``compact``) only the fault-free ones are solved, gathered into fewer lanes.
    ``(theta 3-tuple, hit)``."""
    args = (P[0], P[1], norm_p, arg_p, ref[0], ref[1], ref[2], inv)
    if compact and P[0].ndim == 1 and P[0].shape[0] >= COMPACT_MIN:
        return compacted(code0, functools.partial(sweep_ik, consts), args)
    return sweep_ik(consts, *args)


def nearest_arm3(
    lengths: jax.Array,
    lo: jax.Array,
    hi: jax.Array,
    blocked: jax.Array,
    theta0: jax.Array,
    target: jax.Array,
    ref: jax.Array,
    tol: float,
    dtol: float | jax.Array,
    compact: bool = True,
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """The nearest reachable point for a 3-joint arm, element-wise over any batch shape.

    The candidates and IK sub-problems of
    :func:`~jaxfdi.kinematics.enumeration.nearest_enumerated` (same answers up to rounding),
    each evaluated once per target (see the module docstring). Best with the batch as the
    innermost axis (``(J, B)`` arrays).

    Args:
      lengths, lo, hi: (3,) arm arrays (m, rad, rad).
      blocked, theta0, ref: (3, ...) joint-major arrays (``...`` the batch shape; bool, rad, rad).
      target: (2, ...) in m.
      tol, dtol: angle tolerance (rad) and distance tolerance (m), see
        :func:`~jaxfdi.kinematics.geometry.tolerances`.
      compact: static; a 1-D batch of at least ``COMPACT_MIN`` solves its fault-free
        targets gathered apart (``arm3_ik.compacted``): faster to run on mixed batches, but
        that part compiles twice. False solves every lane (same answers up to rounding).
    Returns:
      ``(point (2, ...) m, theta (3, ...) rad, distance (...) m, reachable (...) bool)``.
    """
    scale, inv, P, dtol_s, l = _similarity(lengths, target, dtol)
    ctol = 1e-12 if jnp.finfo(target.dtype).bits >= 64 else 1e-6
    free = ~blocked
    one = jnp.ones_like(P[0])
    zero = jnp.zeros_like(P[0])
    cis_t0, cis_lo, cis_hi, T, R = _joint_ends(lo, hi, blocked, theta0, P[0].ndim)
    w1, w2, u02, d1, d2, tips = _chains(l, R, P)
    codes, c_t0, pair = _pair_subproblem(blocked, free, cis_t0, d1, P, l, one, zero)
    ang, nrm, nz, tip_d = _polar(P, pair[3], w1, w2, d1, d2, u02, tips)
    raw, wn01, wn02 = _raw_swings(ang, nrm, nz, T, l, P[0].shape, target.dtype)
    cands = _candidates(raw, T, free, tip_d, nrm, wn01, wn02, l, (lo, hi), ref, ctol)
    dmin, th_c = _nearest_candidate(cands, ref, dtol_s, P[0].shape, target.dtype)
    th_pair, hit_pair = _pair_ik(codes, c_t0, pair, (ang.uw, nrm.uw), (lo, hi, cis_lo, cis_hi), theta0, ref, tol, dtol_s, one, zero)
    th_sweep, hit_sweep = _sweep_stage(codes[0], P, nrm.p, ang.p, ref, inv, (lengths, lo, hi, cis_lo, cis_hi, tol, dtol), compact)
    hit_any = hit_pair | (codes[0] & hit_sweep)
    th_ik = tuple(jnp.where(codes[0], a, b) for a, b in zip(th_sweep, th_pair))
    reachable = hit_any | (dmin <= dtol_s)
    theta = jnp.stack([jnp.where(hit_any, a, b) for a, b in zip(th_ik, th_c)])
    phi = jnp.cumsum(theta, axis=0)
    cx, cy = cis_xy(phi)
    l0, l1, l2 = l
    tip = (l0 * cx[0] + l1 * cx[1] + l2 * cx[2], l0 * cy[0] + l1 * cy[1] + l2 * cy[2])
    dist = norm(sub(tip, P)) * scale
    return jnp.stack([tip[0] * scale, tip[1] * scale]), theta, dist, reachable
