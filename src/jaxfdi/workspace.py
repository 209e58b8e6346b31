"""Fault zones, exact reachability and the exact nearest reachable point (paper, section 4).

With the joints of ``lock.mask`` blocked at ``lock.theta0`` and the free joints in their
limits, the tip reaches the image of a box. Everything here is closed form, fixed-shape and
branch-free in the mask, so it runs under ``jit``/``vmap``/``lax.scan`` with a *traced* lock
(each scenario its own blocked set), in float32 or float64:

- :func:`zone_arcs`: the circular arcs that can bound the reachable set (Step 1's
  "database"): centre, radius, angular span, and the joint state each comes from.
- :func:`is_reachable`: exact membership (closed-form IK for one or two free joints; for the
  redundant fault-free case a sweep of joint 1 over its feasible intervals, whose endpoints
  are closed-form crossings of the two-joint sub-problem's border arcs).
- :func:`nearest_reachable`: the globally nearest reachable tip point and the angles reaching
  it (at the optimum each free joint inside its limits lies on the line
  tip-target, so the optimum is one of finitely many closed-form candidates).
- :func:`optimal_reachable`: the gradient route (optax, multi-start) for criteria without a
  closed form.

Conventions: relative joint angles in rad, lengths and points in m, joints indexed 0..J-1 in
arrays (numbered 1..J for people). Arms of 1 to 3 joints. A mask entry counts as blocked when
it is ``True`` or ``> 0.5``. Batching: ``target (..., 2)``, ``lock.mask/theta0 (..., J)`` and
``current (..., J)`` broadcast against each other over the leading axes; the arm is shared.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ._validation import as_float_array, check_positive_int, is_concrete
from .arm import Arm, forward_kinematics
from .faults import Lock, validate_lock

TWO_PI = 2 * np.pi
MAX_JOINTS = 3

# Joint states in :class:`ZoneArcs.status` (why an arc exists).
BLOCKED, AT_LOWER, AT_UPPER, MOVING, STRAIGHT, FOLDED = range(6)
STATUS_NAMES = ("blocked", "at lower limit", "at upper limit", "moving", "straight", "folded back")

__all__ = [
    "NearestResult",
    "ZoneArcs",
    "zone_arcs",
    "border_samples",
    "is_reachable",
    "nearest_reachable",
    "optimal_reachable",
    "distance_criterion",
    "motion_criterion",
    "describe_arc",
]


# ----------------------------------------------------------------------------- results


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


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ZoneArcs:
    """Candidate border arcs of the reachable set (a fixed number ``A`` per lock).

    Arc ``a`` is ``center + radius * (cos t, sin t)`` for ``t`` in ``[start, start + span]``.
    The border of the zone is contained in the union of the valid arcs (degenerate arcs of
    radius 0 are the corner points, e.g. the single point when every joint is blocked); an
    arc may lie partly inside the zone, see :func:`border_samples`.

    Attributes:
      center: (..., A, 2) rotation centre in m (the position of the moving joint).
      radius: (..., A) in m.
      start:  (..., A) start angle in rad (absolute, from the x axis).
      span:   (..., A) angular span in rad, in ``[0, 2 pi]`` (counter-clockwise).
      status: (..., A, J) int, per joint one of ``BLOCKED, AT_LOWER, AT_UPPER, MOVING,
              STRAIGHT, FOLDED`` (a fold is a singular configuration: the joint sits where
              its outer chain is aligned with, or folded back onto, the chain before it).
      theta:  (..., A, J) joint angles at the arc start (the moving joint at its lower limit).
      valid:  (..., A) bool, the arc exists for this lock (fold angles within the limits).
    """

    center: jax.Array
    radius: jax.Array
    start: jax.Array
    span: jax.Array
    status: jax.Array
    theta: jax.Array
    valid: jax.Array


# ----------------------------------------------------------------------------- safe math
# Double-where: the untaken branch gets a harmless input, so neither its value nor its
# derivative is NaN/inf (a NaN in an untaken branch still poisons the gradient).


def _cis(t):
    return jax.lax.complex(jnp.cos(t), jnp.sin(t))


def _real_to_complex(x):
    return jax.lax.complex(x, jnp.zeros_like(x))


def _abs2(z):
    return jnp.real(z) ** 2 + jnp.imag(z) ** 2


def _safe_abs(z):
    r2 = _abs2(z)
    ok = r2 > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, r2, 1.0)), 0.0)


def _safe_arg(z):
    x, y = jnp.real(z), jnp.imag(z)
    ok = (x * x + y * y) > 0
    return jnp.where(ok, jnp.arctan2(jnp.where(ok, y, 0.0), jnp.where(ok, x, 1.0)), 0.0)


def _safe_unit(z):
    r = _safe_abs(z)
    ok = r > 0
    return jnp.where(ok, z / jnp.where(ok, r, 1.0), jnp.ones_like(z))


def _safe_arccos(x):
    inside = jnp.abs(x) < 1
    return jnp.where(inside, jnp.arccos(jnp.where(inside, x, 0.0)), jnp.where(x > 0, 0.0, np.pi))


def _safe_div(a, b):
    ok = b != 0
    return jnp.where(ok, a / jnp.where(ok, b, 1.0), 0.0)


def _argmin_take(score, *values):
    """``values[argmin(score)]`` along the leading axis by one-hot masking, not a gather (gathers
    under vmap are slow on CPU). Returns (min score, taken values...)."""
    k = jnp.argmin(score)
    hot = jnp.arange(score.shape[0]) == k
    out = [jnp.sum(jnp.where(hot.reshape(hot.shape + (1,) * (v.ndim - 1)), v, 0), axis=0) for v in values]
    return (jnp.min(score), *out)


def _tolerances(dtype):
    """(angle tol in rad, distance tol per m of arm reach): rounding headroom, not physics.

    Angles may overshoot a limit by the angle tol and are then clipped; the configuration
    counts only if its tip still hits the target within the (much tighter) distance tol. The
    angle tol is ~sqrt(eps) because arccos near a fold (a singular configuration) turns an
    eps rounding into a sqrt(eps) angle, which moves the tip only by O(eps) there.
    """
    return (1e-7, 1e-10) if jnp.finfo(dtype).bits >= 64 else (1e-3, 2e-5)


def _wrap(t, lo, hi, ref, tol):
    """The 2 pi-representative of ``t`` in ``[lo, hi]`` nearest ``ref``; (angle, exists)."""
    n_lo = jnp.ceil((lo - tol - t) / TWO_PI)
    n_hi = jnp.floor((hi + tol - t) / TWO_PI)
    n = jnp.clip(jnp.round((ref - t) / TWO_PI), n_lo, n_hi)
    return jnp.clip(t + TWO_PI * n, lo, hi), n_lo <= n_hi


# ----------------------------------------------------------------------------- chain geometry


def _chain(lengths, th, a, b):
    """Vector from joint ``a`` to joint ``b`` (``b = J``: the tip), in the frame of link ``a``.

    Uses only ``th[a+1 .. b-1]`` (static indices), so unknown angles elsewhere do not matter.
    """
    z = _real_to_complex(lengths[a])
    ang = jnp.zeros_like(lengths[a])
    for j in range(a + 1, b):
        ang = ang + th[j]
        z = z + lengths[j] * _cis(ang)
    return z


def _base(lengths, th, a):
    """Position of joint ``a`` (complex, m) and ``phi_{a-1} = th[0] + .. + th[a-1]``."""
    zero = jnp.zeros_like(lengths[0])
    p = _real_to_complex(zero)
    phi = zero
    for j in range(a):
        phi = phi + th[j]
        p = p + lengths[j] * _cis(phi)
    return p, phi


def _tip(lengths, theta):
    """Tip as complex, ``theta (..., J)`` -> (...)."""
    phi = jnp.cumsum(theta, axis=-1)
    return jnp.sum(lengths * _cis(phi), axis=-1)


def _groups(n):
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


def _group_chain(lengths, lo, hi, blocked, theta0, ref, tol, interior, combos, folds):
    """Fills every joint of a group's K members except the first interior joint.

    Returns (theta list of (K,) arrays, valid (K,), p_i1, phi_{i1-1}, w_i1) where ``w_i1`` is
    the vector from the first interior joint to the tip in that joint's link frame.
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
    w = _chain(lengths, th, interior[-1], n)
    for m in range(len(interior) - 1, 0, -1):
        a, b = interior[m - 1], interior[m]
        u = _chain(lengths, th, a, b)
        c = sum((th[j] for j in range(a + 1, b)), zero)
        s = jnp.asarray(folds[:, m - 1], lo.dtype)
        # joint b puts its outer chain along u (s = +1) or against it (s = -1)
        ang = _safe_arg(u * jnp.conj(w)) - c + jnp.where(s > 0, 0.0, np.pi)
        ang, ok = _wrap(ang, lo[b], hi[b], ref[b], tol)
        th[b] = ang
        valid = valid & ok
        w = u + s * _safe_abs(w) * _safe_unit(u)
    p, phi = _base(lengths, th, interior[0])
    shape = (K,)
    return th, valid, jnp.broadcast_to(p, shape), jnp.broadcast_to(phi, shape), jnp.broadcast_to(w, shape)


# ----------------------------------------------------------------------------- unbatched cores


def _nearest_candidates(lengths, lo, hi, blocked, theta0, target, ref, tol):
    """All closed-form stationary configurations of the distance.

    Returns (C, J) angles, (C,) valid, (C,) tip-target distances in m.
    """
    n = lengths.shape[0]
    P = jax.lax.complex(target[0], target[1])
    thetas, valids, dists = [], [], []
    for interior, combos, folds in _groups(n):
        th, valid, p, phi, w = _group_chain(lengths, lo, hi, blocked, theta0, ref, tol, interior, combos, folds)
        if interior:
            i1 = interior[0]
            # the first interior joint swings the (now rigid) outer chain towards the target
            ang = _safe_arg((P - p) * jnp.conj(w)) - phi
            ang, ok = _wrap(ang, lo[i1], hi[i1], ref[i1], tol)
            th[i1] = ang
            valid = valid & ok
            # tip = p + |w| unit(P - p) (clipping moved it by a rounding at most)
            dist = jnp.abs(_safe_abs(P - p) - _safe_abs(w))
        else:
            dist = _safe_abs(_tip(lengths, jnp.stack(th, -1)) - P)
        thetas.append(jnp.stack(th, -1))
        valids.append(valid)
        dists.append(dist)
    return jnp.concatenate(thetas), jnp.concatenate(valids), jnp.concatenate(dists)


def _ik2(q, u, w, duw, c, lo_a, hi_a, lo_b, hi_b, ref_a, ref_b, tol):
    """Two free joints a < b: ``e^{i th_a} (u + e^{i (c + th_b)} w) = q`` (complex, broadcast).

    ``duw = arg u - arg w`` (precomputed: it is often the same for every target). Returns
    th_a, th_b, ok, resid with a trailing branch axis of 2 (elbow signs); ok covers the limits
    and the law-of-cosines domain (with rounding headroom), resid is the tip miss in m with
    the clipped angles.
    """
    nu, nw, nq2 = _safe_abs(u), _safe_abs(w), _abs2(q)
    cosv = _safe_div(nq2 - nu * nu - nw * nw, 2 * nu * nw)
    x = _safe_arccos(jnp.clip(cosv, -1.0, 1.0))
    in_domain = jnp.abs(cosv) <= 1 + 10 * tol
    tas, tbs, oks, res = [], [], [], []
    for s in (1.0, -1.0):
        tb, ok_b = _wrap(s * x + duw - c, lo_b, hi_b, ref_b, tol)
        v = u + _cis(c + tb) * w
        ta, ok_a = _wrap(_safe_arg(q * jnp.conj(v)), lo_a, hi_a, ref_a, tol)  # arg q - arg v
        tas.append(ta)
        tbs.append(tb)
        oks.append(ok_a & ok_b & in_domain)
        res.append(_safe_abs(_cis(ta) * v - q))
    return jnp.stack(tas, -1), jnp.stack(tbs, -1), jnp.stack(oks, -1), jnp.stack(res, -1)


def _sweep_samples(lengths, lo, hi, P, ref, tol):
    """Joint-1 samples that decide the redundant (3 free joints) case exactly, (E,).

    For a fixed theta_1 the sub-problem of joints 2, 3 is closed form; its feasibility can
    only change where ``e^{-i theta_1} P`` crosses one of its border circles
    ``|e^{-i theta_1} P - C| = rho``: joint 3 at a limit or folded (C = l1), joint 2 at a limit
    (C = l1 + l2 e^{i lim}). Those crossings (closed form) and the limits cut
    ``[lo_1, hi_1]`` into gaps of constant feasibility; the samples are the interior points
    of each gap nearest ``ref_1`` (least joint-1 motion in that gap), (E,).
    """
    l0, l1, l2 = lengths[0], lengths[1], lengths[2]
    C = jnp.stack([_real_to_complex(l0)] * 4 + [l0 + l1 * _cis(lo[1]), l0 + l1 * _cis(hi[1])])
    rho = jnp.stack([_safe_abs(l1 + l2 * _cis(lo[2])), _safe_abs(l1 + l2 * _cis(hi[2])), l1 + l2, jnp.abs(l1 - l2), l2, l2])
    nP = _safe_abs(P)
    nC = _safe_abs(C)
    k = _safe_div(nP * nP + nC * nC - rho * rho, 2 * nP * nC)
    exists = (jnp.abs(k) <= 1) & (nP * nC > 0)
    x = _safe_arccos(jnp.clip(k, -1.0, 1.0))
    t = _safe_arg(P) - _safe_arg(C)
    t, ok = _wrap(jnp.concatenate([t + x, t - x]), lo[0], hi[0], ref[0], tol)
    e = jnp.concatenate([jnp.stack([lo[0], hi[0]]), jnp.where(jnp.concatenate([exists, exists]) & ok, t, lo[0])])
    # next cut above each one (sort-free, E is small); one sample strictly inside each gap,
    # as near ref_1 as that allows (feasibility is constant on the open gap)
    above = jnp.where(e[None, :] > e[:, None], e[None, :], jnp.inf)
    nxt = jnp.min(above, axis=1)
    nxt = jnp.where(jnp.isfinite(nxt), nxt, e)
    margin = 1e-3 * (nxt - e)
    return jnp.clip(ref[0], e + margin, nxt - margin)


def _ik_all(lengths, lo, hi, blocked, theta0, target, ref, tol, dtol):
    """Exact IK with two or three free joints for the (traced) blocked set.

    Every two-joint sub-problem (each pair of free joints with the third blocked, and joints
    2, 3 at each joint-1 sweep sample) is one vectorised closed-form solve; the case of the
    actual blocked set is selected by its fault code. Returns (theta (J,), reachable); with
    fewer than two free joints ``reachable`` is False here (the candidates cover it).
    """
    n = lengths.shape[0]
    P = jax.lax.complex(target[0], target[1])
    if n < 2:
        return theta0, jnp.asarray(False)
    pairs = list(itertools.combinations(range(n), 2))
    th = [theta0[i] for i in range(n)]
    rows = []  # per sub-problem: q, u, w, c, a, b  (a, b static joint indices)
    for a, b in pairs:
        p, phi = _base(lengths, th, a)
        c = sum((th[j] for j in range(a + 1, b)), jnp.zeros_like(lo[0]))
        rows.append(((P - p) * _cis(-phi), _chain(lengths, th, a, b), _chain(lengths, th, b, n), c))
    q, u, w, c = (jnp.stack(x) for x in zip(*rows))
    duw = _safe_arg(u * jnp.conj(w))
    ia = np.array([a for a, _ in pairs])
    ib = np.array([b for _, b in pairs])
    n_pairs = len(pairs)
    if n == 3:
        samples = _sweep_samples(lengths, lo, hi, P, ref, tol)
        m = samples.shape[0]
        q = jnp.concatenate([q, P * _cis(-samples) - lengths[0]])
        u = jnp.concatenate([u, jnp.broadcast_to(_real_to_complex(lengths[1]), (m,))])
        w = jnp.concatenate([w, jnp.broadcast_to(_real_to_complex(lengths[2]), (m,))])
        c = jnp.concatenate([c, jnp.zeros((m,), lo.dtype)])
        # arg l2 - arg l3 = 0 for the sweep rows: computed once, not per target
        duw = jnp.concatenate([duw, jnp.zeros((m,), lo.dtype)])
        ia = np.concatenate([ia, np.ones(m, int)])
        ib = np.concatenate([ib, np.full(m, 2)])
    ta, tb, ok, resid = _ik2(q, u, w, duw, c, lo[ia], hi[ia], lo[ib], hi[ib], ref[ia], ref[ib], tol)  # (R, 2)
    R = q.shape[0]
    hit = ok & (resid <= dtol)
    # least motion from ref over the free joints: the others sit at theta0 = ref
    motion = (ta - ref[ia][:, None]) ** 2 + (tb - ref[ib][:, None]) ** 2
    if n == 3:
        motion = motion.at[n_pairs:].add(((samples - ref[0]) ** 2)[:, None])
    score = jnp.where(hit, motion, jnp.inf)  # (R, 2)

    t1 = jnp.broadcast_to(samples[:, None], (R - n_pairs, 2)) if n == 3 else None

    def pick(start, stop):
        vals = [ta[start:stop].reshape(-1), tb[start:stop].reshape(-1)]
        if start >= n_pairs:
            vals.append(t1.reshape(-1))
        best, *taken = _argmin_take(score[start:stop].reshape(-1), *vals)
        return taken, jnp.isfinite(best)

    code = jnp.sum(blocked.astype(jnp.int32) * (2 ** jnp.arange(n, dtype=jnp.int32)))
    theta = theta0
    found = jnp.asarray(False)
    for fault in range(2**n):
        free = tuple(i for i in range(n) if not (fault >> i) & 1)
        if len(free) == 2:
            r = pairs.index(free)
            (t_a, t_b), o_ = pick(r, r + 1)
            t_ = theta0.at[free[0]].set(t_a).at[free[1]].set(t_b)
        elif len(free) == 3:
            (t_a, t_b, t_1), o_ = pick(n_pairs, R)
            t_ = jnp.stack([t_1, t_a, t_b])
        else:
            continue
        sel = code == fault
        theta = jnp.where(sel, t_, theta)
        found = jnp.where(sel, o_, found)
    return theta, found


def _nearest_one(lengths, lo, hi, blocked, theta0, target, ref, tol, dtol):
    ctol = 1e-12 if jnp.finfo(lo.dtype).bits >= 64 else 1e-6
    th_ik, ik_hit = _ik_all(lengths, lo, hi, blocked, theta0, target, ref, tol, dtol)
    # no arccos among the candidates: a tight angle tolerance keeps clipping negligible
    cands, valid, d = _nearest_candidates(lengths, lo, hi, blocked, theta0, target, ref, ctol)
    P = jax.lax.complex(target[0], target[1])
    dmin = jnp.min(jnp.where(valid, d, jnp.inf))
    # ties (several equally near points) go to the least joint motion from ref
    tie = valid & (d <= dmin + dtol)
    motion = jnp.sum((cands - ref) ** 2, axis=-1)
    _, th_c = _argmin_take(jnp.where(tie, motion, jnp.inf), cands)
    # a candidate hitting the target is an IK solution too (0 or 1 free joint: the only one)
    reachable = ik_hit | (dmin <= dtol)
    theta = jnp.where(ik_hit, th_ik, th_c)
    tip = _tip(lengths, theta)
    point = jnp.stack([jnp.real(tip), jnp.imag(tip)])
    return NearestResult(point, theta, _safe_abs(tip - P), reachable)


# ----------------------------------------------------------------------------- batching + checks


def _prepare(arm: Arm, lock: Lock, target, current):
    """Validates concrete inputs, picks the dtype, broadcasts the batch axes."""
    n = int(np.shape(arm.lengths)[-1])
    if not 1 <= n <= MAX_JOINTS:
        raise ValueError(f"workspace functions support arms of 1 to {MAX_JOINTS} joints, got {n}")
    if is_concrete(target):
        t = as_float_array("target", target)
        if t.ndim < 1 or t.shape[-1] != 2:
            raise ValueError(f"target must have shape (..., 2) (x, y in m), got {t.shape}")
    if np.shape(lock.mask)[-1:] != (n,) or np.shape(lock.theta0)[-1:] != (n,):
        raise ValueError(f"lock.mask and lock.theta0 must have shape (..., {n}), got {np.shape(lock.mask)} and {np.shape(lock.theta0)}")
    validate_lock(arm, lock)
    if current is not None:
        if is_concrete(current):
            as_float_array("current", current)
        if np.shape(current)[-1:] != (n,):
            raise ValueError(f"current must have shape (..., {n}) (joint angles in rad), got {np.shape(current)}")
    target = jnp.asarray(target)
    dtype = jnp.result_type(target.dtype, float) if not jnp.issubdtype(target.dtype, jnp.floating) else target.dtype
    target = target.astype(dtype)
    lengths = jnp.asarray(arm.lengths, dtype)
    lo = jnp.asarray(arm.lower, dtype)
    hi = jnp.asarray(arm.upper, dtype)
    mask = jnp.asarray(lock.mask)
    blocked = mask if mask.dtype == jnp.bool_ else mask > 0.5
    theta0 = jnp.asarray(lock.theta0, dtype)
    if current is None:
        current = jnp.broadcast_to(0.5 * (lo + hi), (n,))  # no preference: the middle of the box
    current = jnp.asarray(current, dtype)
    ref = jnp.where(blocked, theta0, current)
    batch = jnp.broadcast_shapes(target.shape[:-1], blocked.shape[:-1], theta0.shape[:-1], ref.shape[:-1])
    args = (
        jnp.broadcast_to(blocked, batch + (n,)),
        jnp.broadcast_to(theta0, batch + (n,)),
        jnp.broadcast_to(target, batch + (2,)),
        jnp.broadcast_to(ref, batch + (n,)),
    )
    ang_tol, d_tol = _tolerances(dtype)
    dtol = d_tol * jnp.maximum(jnp.sum(lengths), 1.0)
    return (lengths, lo, hi), args, batch, ang_tol, dtol


@functools.partial(jax.jit, static_argnums=(0, 3, 4))
def _batched_jit(fn, arm_arrays, args, batch, tol, dtol):
    one = lambda b, t0, p, r: fn(*arm_arrays, b, t0, p, r, tol, dtol)  # noqa: E731
    if batch == ():
        return one(*args)
    flat = [a.reshape((-1,) + a.shape[len(batch):]) for a in args]
    out = jax.vmap(one)(*flat)
    return jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]), out)


def _batched(fn, arm_arrays, args, batch, tol, dtol):
    # jit here so eager calls do not dispatch hundreds of tiny ops; nested in a user's jit
    # this is inlined
    return _batched_jit(fn, arm_arrays, args, tuple(batch), float(tol), dtol)


def is_reachable(arm: Arm, lock: Lock, target: jax.Array) -> jax.Array:
    """Whether the tip can reach ``target`` with ``lock``'s joints blocked: exact, not sampled.

    Args:
      arm:    the arm (1 to 3 joints).
      lock:   blocked joints ``mask (..., J)`` and their angles ``theta0 (..., J)`` in rad;
              may be traced (the case is selected with ``where``, never a Python branch).
      target: (..., 2) tip target in m.
    Returns:
      (...,) bool. Points within rounding headroom (about 1e-10 m in float64, 5e-5 m in
      float32) of the border count as reachable.
    """
    arm_arrays, args, batch, tol, dtol = _prepare(arm, lock, target, None)
    # the same compiled function as nearest_reachable (reachability needs its candidates anyway)
    return _batched(_nearest_one, arm_arrays, args, batch, tol, dtol).reachable


def nearest_reachable(arm: Arm, lock: Lock, target: jax.Array, current: jax.Array | None = None) -> NearestResult:
    """The globally nearest reachable tip point and the joint angles reaching it (closed form).

    For a reachable target: the IK solution of the free joints nearest to ``current`` (least
    squared joint motion; exact with one or two free joints, the best of the closed-form
    sweep samples of joint 1 in the redundant fault-free case). Otherwise the optimum is
    one of the closed-form stationary configurations (free joints at a limit, or inside and
    aligned with the tip-target line); all are evaluated, the feasible nearest kept, ties
    broken by least motion from ``current``. No iterations.

    Args:
      arm:     the arm (1 to 3 joints).
      lock:    ``mask (..., J)``, ``theta0 (..., J)`` in rad; may be traced.
      target:  (..., 2) in m.
      current: optional (..., J) present joint angles in rad (default: the middle of the limits).
    Returns:
      :class:`NearestResult` with ``point (..., 2)``, ``theta (..., J)``, ``distance (...)``,
      ``reachable (...)``, broadcast over the leading axes of the inputs.
    """
    arm_arrays, args, batch, tol, dtol = _prepare(arm, lock, target, current)
    return _batched(_nearest_one, arm_arrays, args, batch, tol, dtol)


# ----------------------------------------------------------------------------- zones


def zone_arcs(arm: Arm, lock: Lock) -> ZoneArcs:
    """The arcs that bound the tip's reachable set for ``lock`` (the paper's Step 1 database).

    Each arc is traced by one moving joint sweeping its whole range while every other free
    joint sits at a limit or at a fold (singular configuration), blocked joints at theta0:
    with no joint blocked this is zone 0, with joint k blocked zone I/II/III (fig. 4); two
    blocked joints give a single arc, three a point (radius 0). Fixed shape, ``A`` = 36 for
    three joints; ``valid`` marks the arcs that exist for this lock.

    Args:
      arm:  the arm (1 to 3 joints).
      lock: ``mask (..., J)``, ``theta0 (..., J)`` in rad; may be traced.
    Returns:
      :class:`ZoneArcs` with leading axes of the lock.
    """
    n = int(np.shape(arm.lengths)[-1])
    if not 1 <= n <= MAX_JOINTS:
        raise ValueError(f"zone_arcs supports arms of 1 to {MAX_JOINTS} joints, got {n}")
    validate_lock(arm, lock)
    theta0 = jnp.asarray(lock.theta0)
    dtype = theta0.dtype if jnp.issubdtype(theta0.dtype, jnp.floating) else jnp.result_type(float)
    lengths, lo, hi = (jnp.asarray(x, dtype) for x in (arm.lengths, arm.lower, arm.upper))
    mask = jnp.asarray(lock.mask)
    blocked = mask if mask.dtype == jnp.bool_ else mask > 0.5
    tol, _ = _tolerances(dtype)
    batch = jnp.broadcast_shapes(blocked.shape[:-1], theta0.shape[:-1])

    b = jnp.broadcast_to(blocked, batch + (n,))
    t0 = jnp.broadcast_to(theta0, batch + (n,)).astype(dtype)
    return _zone_arcs_jit((lengths, lo, hi), b, t0, tuple(batch), float(tol))


@functools.partial(jax.jit, static_argnums=(3, 4))
def _zone_arcs_jit(arm_arrays, b, t0, batch, tol):
    lengths, lo, hi = arm_arrays
    n = lengths.shape[0]

    def one(blocked, theta0):
        ref = jnp.where(blocked, theta0, 0.5 * (lo + hi))
        rows = []
        for interior, combos, folds in _groups(n):
            th, valid, p, phi, w = _group_chain(lengths, lo, hi, blocked, theta0, ref, tol, interior, combos, folds)
            K = combos.shape[0]
            status = [jnp.where(blocked[i], BLOCKED, jnp.where(combos[:, i] == 0, AT_LOWER, AT_UPPER)) for i in range(n)]
            if interior:
                i1 = interior[0]
                th[i1] = jnp.broadcast_to(lo[i1], (K,))
                status[i1] = jnp.full((K,), MOVING)
                for j, m in enumerate(interior[1:]):
                    status[m] = jnp.where(folds[:, j] > 0, STRAIGHT, FOLDED)
                center = jnp.stack([jnp.real(p), jnp.imag(p)], -1)
                radius = _safe_abs(w)
                start = phi + lo[i1] + _safe_arg(w)
                span = jnp.broadcast_to(jnp.minimum(hi[i1] - lo[i1], TWO_PI), (K,))
            else:
                tip = _tip(lengths, jnp.stack(th, -1))
                center = jnp.stack([jnp.real(tip), jnp.imag(tip)], -1)
                radius = start = span = jnp.zeros((K,), lo.dtype)
            rows.append((center, radius, start, span, jnp.stack(status, -1).astype(jnp.int32), jnp.stack(th, -1), valid))
        c, r, s0, sp, st, th, v = (jnp.concatenate(x) for x in zip(*rows))
        return ZoneArcs(c, r, s0, sp, st, th, v)

    if batch == ():
        return one(b, t0)
    out = jax.vmap(one)(b.reshape(-1, n), t0.reshape(-1, n))
    return jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]), out)


def describe_arc(status) -> str:
    """Human text of one arc's ``status (J,)`` row, joints numbered from 1."""
    return "; ".join(f"J{i + 1} {STATUS_NAMES[int(s)]}" for i, s in enumerate(np.asarray(status)))


def border_samples(arm: Arm, lock: Lock, n_samples: int = 129, offset: float | None = None):
    """Points along the valid zone arcs and whether each lies on the zone's border.

    A sample is on the border when exactly one of the two points ``offset`` m off the arc
    (along its normal; default 1e-6 m in float64, 1e-3 m in float32) is reachable; radius-0 arcs (points) count as border when valid.
    Concrete (unbatched) lock only; this is for plots and tables.

    Returns:
      points (A, n_samples, 2) in m, on_border (A, n_samples) bool, arcs (:class:`ZoneArcs`).
    """
    n_samples = check_positive_int("n_samples", n_samples)
    arcs = zone_arcs(arm, lock)
    if offset is None:  # well above the reachability headroom of the dtype
        offset = 1e-6 if jnp.finfo(arcs.radius.dtype).bits >= 64 else 1e-3
    t = arcs.start[:, None] + arcs.span[:, None] * jnp.linspace(0.0, 1.0, n_samples)
    dirs = jnp.stack([jnp.cos(t), jnp.sin(t)], -1)
    pts = arcs.center[:, None, :] + arcs.radius[:, None, None] * dirs
    inner = is_reachable(arm, lock, pts - offset * dirs)
    outer = is_reachable(arm, lock, pts + offset * dirs)
    point_arc = arcs.radius[:, None] <= 0
    on = arcs.valid[:, None] & jnp.where(point_arc, True, inner != outer)
    return pts, on, arcs


# ----------------------------------------------------------------------------- gradient route


def distance_criterion(tip, theta, target):
    """Squared tip-target distance in m^2 (same minimiser as the distance, smooth at 0)."""
    return jnp.sum((tip - target) ** 2)


def motion_criterion(weight: float, current):
    """``|tip - target|^2 + weight |theta - current|^2``: reach while moving the joints little."""

    def criterion(tip, theta, target):
        return jnp.sum((tip - target) ** 2) + weight * jnp.sum((theta - current) ** 2)

    return criterion


def optimal_reachable(
    arm: Arm,
    lock: Lock,
    target: jax.Array,
    criterion: Callable | None = None,
    *,
    n_starts: int = 16,
    steps: int = 400,
    learning_rate: float = 0.05,
    polish_steps: int = 10,
    seed: int = 0,
) -> NearestResult:
    """Minimises ``criterion(tip, theta, target)`` over the free joints by projected Adam.

    The gradient route for criteria with no closed form (e.g. :func:`motion_criterion`);
    with the default :func:`distance_criterion` it agrees with :func:`nearest_reachable`.
    Joint limits are kept by projecting onto the box after every step; ``n_starts`` starts
    (the box centre, then uniform random) run in parallel, each finished by
    ``polish_steps`` projected Newton steps, and the best final value wins.

    Args:
      arm, lock: as for :func:`nearest_reachable` (lock may be traced).
      target:    (..., 2) in m.
      criterion: scalar function of ``tip (2,)``, ``theta (J,)``, ``target (2,)``.
    Returns:
      :class:`NearestResult` (``reachable`` = distance within 1e-6 m).
    """
    import optax

    n_starts = check_positive_int("n_starts", n_starts)
    steps = check_positive_int("steps", steps)
    criterion = distance_criterion if criterion is None else criterion
    arm_arrays, (blocked, theta0, target_b, _), batch, _, _ = _prepare(arm, lock, target, None)
    lengths, lo, hi = arm_arrays
    n = lengths.shape[0]
    dtype = lo.dtype
    schedule = optax.cosine_decay_schedule(learning_rate, steps, alpha=1e-3)
    opt = optax.adam(schedule)
    key = jax.random.PRNGKey(seed)

    def one(blocked, theta0, tgt, key):
        u = jax.random.uniform(key, (n_starts, n), dtype)
        u = u.at[0].set(0.5)
        starts = lo + (hi - lo) * u

        def full(th):
            return jnp.where(blocked, theta0, th)

        def loss(th):
            th = full(th)
            return criterion(forward_kinematics(arm_like, th), th, tgt)

        def run(th):
            state = opt.init(th)

            def step(carry, _):
                th, state = carry
                g = jax.grad(loss)(th)
                upd, state = opt.update(g, state, th)
                th = jnp.clip(optax.apply_updates(th, upd), lo, hi)  # projection onto the box
                return (th, state), None

            (th, _), _ = jax.lax.scan(step, (th, state), None, length=steps)

            def polish(th, _):
                # projected, regularised Newton on the joints that are free and not pushed
                # against a limit: Adam alone crawls where the arm is nearly stretched
                g = jax.grad(loss)(th)
                h = jax.hessian(loss)(th)
                active = blocked | ((th <= lo) & (g > 0)) | ((th >= hi) & (g < 0))
                keep = ~active
                g = jnp.where(keep, g, 0.0)
                h = jnp.where(keep[:, None] & keep[None, :], h, jnp.eye(n, dtype=dtype))
                shift = jnp.maximum(0.0, -jnp.min(jnp.linalg.eigvalsh(h))) + 1e-12
                step_ = jnp.linalg.solve(h + shift * jnp.eye(n, dtype=dtype), g)
                new = jnp.clip(th - step_, lo, hi)
                return jnp.where(loss(new) < loss(th), new, th), None

            th, _ = jax.lax.scan(polish, th, None, length=polish_steps)
            return full(th), loss(th)

        ths, vals = jax.vmap(run)(starts)
        th = ths[jnp.argmin(vals)]
        tip = forward_kinematics(arm_like, th)
        d = jnp.sqrt(jnp.sum((tip - tgt) ** 2))
        return NearestResult(tip, th, d, d <= 1e-6)

    arm_like = Arm.__new__(Arm)  # the arrays already checked; skip re-validation under tracing
    object.__setattr__(arm_like, "lengths", lengths)
    object.__setattr__(arm_like, "lower", lo)
    object.__setattr__(arm_like, "upper", hi)
    if batch == ():
        return one(blocked, theta0, target_b, key)
    size = int(np.prod(batch))
    keys = jax.random.split(key, size)
    flat = [a.reshape((size,) + a.shape[len(batch):]) for a in (blocked, theta0, target_b)]
    out = jax.vmap(one)(*flat, keys)
    return jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]), out)
