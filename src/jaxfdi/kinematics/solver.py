"""The closed-form solver behind the exact kinematics (paper, section 4): candidate
configurations of the free joints (limits, folds, two-link inverse kinematics, sweep
samples), evaluated with ``where`` so a traced lock selects its case without a branch.
"""

from __future__ import annotations

import dataclasses
import itertools

import jax
import jax.numpy as jnp
import numpy as np

TWO_PI = 2 * np.pi


MAX_JOINTS = 3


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


def with_fixed_joints(blocked, theta0, lo, hi):
    """A joint whose limits coincide (``lower == upper``) cannot move: it is blocked at that
    angle, whatever the lock says. Returns ``(blocked, theta0)`` broadcast to ``blocked``'s shape."""
    shape = jnp.broadcast_shapes(jnp.shape(blocked), jnp.shape(theta0))
    fixed = jnp.broadcast_to(hi <= lo, shape)
    return jnp.broadcast_to(blocked, shape) | fixed, jnp.where(fixed, jnp.broadcast_to(lo, shape), jnp.broadcast_to(theta0, shape))


def _cis(t):
    return jax.lax.complex(jnp.cos(t), jnp.sin(t))


def _real_to_complex(x):
    return jax.lax.complex(x, jnp.zeros_like(x))


def _abs2(z):
    return jnp.real(z) ** 2 + jnp.imag(z) ** 2


def safe_abs(z):
    r2 = _abs2(z)
    ok = r2 > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, r2, 1.0)), 0.0)


def safe_arg(z):
    x, y = jnp.real(z), jnp.imag(z)
    ok = (x * x + y * y) > 0
    return jnp.where(ok, jnp.arctan2(jnp.where(ok, y, 0.0), jnp.where(ok, x, 1.0)), 0.0)


def _safe_unit(z):
    r = safe_abs(z)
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


def tolerances(dtype):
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


def tip_point(lengths, theta):
    """Tip as complex, ``theta (..., J)`` -> (...)."""
    phi = jnp.cumsum(theta, axis=-1)
    return jnp.sum(jnp.broadcast_to(lengths, phi.shape) * _cis(phi), axis=-1)


def joint_groups(n):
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


def group_chain(lengths, lo, hi, blocked, theta0, ref, tol, interior, combos, folds):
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
        ang = safe_arg(u * jnp.conj(w)) - c + jnp.where(s > 0, 0.0, np.pi)
        ang, ok = _wrap(ang, lo[b], hi[b], ref[b], tol)
        th[b] = ang
        valid = valid & ok
        w = u + s * safe_abs(w) * _safe_unit(u)
    p, phi = _base(lengths, th, interior[0])
    shape = (K,)
    return th, valid, jnp.broadcast_to(p, shape), jnp.broadcast_to(phi, shape), jnp.broadcast_to(w, shape)


def _nearest_candidates(lengths, lo, hi, blocked, theta0, target, ref, tol):
    """All closed-form stationary configurations of the distance.

    Returns (C, J) angles, (C,) valid, (C,) tip-target distances in m.
    """
    n = lengths.shape[0]
    P = jax.lax.complex(target[0], target[1])
    thetas, valids, dists = [], [], []
    for interior, combos, folds in joint_groups(n):
        th, valid, p, phi, w = group_chain(lengths, lo, hi, blocked, theta0, ref, tol, interior, combos, folds)
        if interior:
            i1 = interior[0]
            # the first interior joint swings the (now rigid) outer chain towards the target
            ang = safe_arg((P - p) * jnp.conj(w)) - phi
            ang, ok = _wrap(ang, lo[i1], hi[i1], ref[i1], tol)
            th[i1] = ang
            valid = valid & ok
            # tip = p + |w| unit(P - p) (clipping moved it by a rounding at most)
            dist = jnp.abs(safe_abs(P - p) - safe_abs(w))
        else:
            dist = safe_abs(tip_point(lengths, jnp.stack(th, -1)) - P)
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
    nu, nw, nq2 = safe_abs(u), safe_abs(w), _abs2(q)
    cosv = _safe_div(nq2 - nu * nu - nw * nw, 2 * nu * nw)
    x = _safe_arccos(jnp.clip(cosv, -1.0, 1.0))
    in_domain = jnp.abs(cosv) <= 1 + 10 * tol
    tas, tbs, oks, res = [], [], [], []
    for s in (1.0, -1.0):
        tb, ok_b = _wrap(s * x + duw - c, lo_b, hi_b, ref_b, tol)
        v = u + _cis(c + tb) * w
        ta, ok_a = _wrap(safe_arg(q * jnp.conj(v)), lo_a, hi_a, ref_a, tol)  # arg q - arg v
        tas.append(ta)
        tbs.append(tb)
        oks.append(ok_a & ok_b & in_domain)
        res.append(safe_abs(_cis(ta) * v - q))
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
    rho = jnp.stack([safe_abs(l1 + l2 * _cis(lo[2])), safe_abs(l1 + l2 * _cis(hi[2])), l1 + l2, jnp.abs(l1 - l2), l2, l2])
    nP = safe_abs(P)
    nC = safe_abs(C)
    k = _safe_div(nP * nP + nC * nC - rho * rho, 2 * nP * nC)
    exists = (jnp.abs(k) <= 1) & (nP * nC > 0)
    x = _safe_arccos(jnp.clip(k, -1.0, 1.0))
    t = safe_arg(P) - safe_arg(C)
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
    duw = safe_arg(u * jnp.conj(w))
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


FAR = 1e8  # m; beyond it the problem is solved scaled down (squares of 1e30 overflow float32)


def nearest_one(lengths, lo, hi, blocked, theta0, target, ref, tol, dtol):
    # similarity: nearest(l, P) = s * nearest(l / s, P / s) with the same angles; s = 1 (and
    # every operation bitwise as without it) for targets within FAR
    scale = jnp.maximum(1.0, jnp.max(jnp.abs(target)) / FAR)
    lengths, target, dtol = lengths / scale, target / scale, dtol / scale
    ctol = 1e-12 if jnp.finfo(lo.dtype).bits >= 64 else 1e-6
    th_ik, ik_hit = _ik_all(lengths, lo, hi, blocked, theta0, target, ref, tol, dtol)
    # no arccos among the candidates: a tight angle tolerance keeps clipping negligible
    cands, valid, d = _nearest_candidates(lengths, lo, hi, blocked, theta0, target, ref, ctol)
    P = jax.lax.complex(target[0], target[1])
    dmin = jnp.min(jnp.where(valid, d, jnp.inf))
    # ties (several equally near points) go to the least joint motion from ref
    tie = valid & (d <= dmin + dtol)
    motion = jnp.sum((cands - ref[None, :]) ** 2, axis=-1)
    _, th_c = _argmin_take(jnp.where(tie, motion, jnp.inf), cands)
    # a candidate hitting the target is an IK solution too (0 or 1 free joint: the only one)
    reachable = ik_hit | (dmin <= dtol)
    theta = jnp.where(ik_hit, th_ik, th_c)
    tip = tip_point(lengths, theta)
    point = jnp.stack([jnp.real(tip), jnp.imag(tip)])
    return NearestResult(point * scale, theta, safe_abs(tip - P) * scale, reachable)
