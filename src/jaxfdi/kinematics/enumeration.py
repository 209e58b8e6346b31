"""The enumerated reference search for the nearest reachable point (paper, section 4), generic
over 1 to 3 joints and one target at a time: every candidate family of
:func:`~jaxfdi.kinematics.geometry.joint_groups` (free joints at a limit, or inside and
aligned with the tip-target line) and every two-joint inverse-kinematics sub-problem, stacked
and evaluated with ``where`` so a traced lock selects its case without a branch.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi.kinematics.geometry import (
    FAR,
    NearestResult,
    abs2,
    cis,
    group_chain,
    joint_base,
    joint_groups,
    link_chain,
    real_to_complex,
    safe_abs,
    safe_arccos,
    safe_arg,
    safe_div,
    tip_point,
    wrap,
)


def _argmin_take(score, *values):
    """``values[argmin(score)]`` along the leading axis by one-hot masking, not a gather (gathers
    under vmap are slow on CPU). Returns (min score, taken values...)."""
    k = jnp.argmin(score)
    hot = jnp.arange(score.shape[0]) == k
    out = [jnp.sum(jnp.where(hot.reshape(hot.shape + (1,) * (v.ndim - 1)), v, 0), axis=0) for v in values]
    return (jnp.min(score), *out)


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
            ang, ok = wrap(ang, lo[i1], hi[i1], ref[i1], tol)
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
    nu, nw, nq2 = safe_abs(u), safe_abs(w), abs2(q)
    cosv = safe_div(nq2 - nu * nu - nw * nw, 2 * nu * nw)
    x = safe_arccos(jnp.clip(cosv, -1.0, 1.0))
    in_domain = jnp.abs(cosv) <= 1 + 10 * tol
    tas, tbs, oks, res = [], [], [], []
    for s in (1.0, -1.0):
        tb, ok_b = wrap(s * x + duw - c, lo_b, hi_b, ref_b, tol)
        v = u + cis(c + tb) * w
        ta, ok_a = wrap(safe_arg(q * jnp.conj(v)), lo_a, hi_a, ref_a, tol)  # arg q - arg v
        tas.append(ta)
        tbs.append(tb)
        oks.append(ok_a & ok_b & in_domain)
        res.append(safe_abs(cis(ta) * v - q))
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
    C = jnp.stack([real_to_complex(l0)] * 4 + [l0 + l1 * cis(lo[1]), l0 + l1 * cis(hi[1])])
    rho = jnp.stack([safe_abs(l1 + l2 * cis(lo[2])), safe_abs(l1 + l2 * cis(hi[2])), l1 + l2, jnp.abs(l1 - l2), l2, l2])
    nP = safe_abs(P)
    nC = safe_abs(C)
    k = safe_div(nP * nP + nC * nC - rho * rho, 2 * nP * nC)
    exists = (jnp.abs(k) <= 1) & (nP * nC > 0)
    x = safe_arccos(jnp.clip(k, -1.0, 1.0))
    t = safe_arg(P) - safe_arg(C)
    t, ok = wrap(jnp.concatenate([t + x, t - x]), lo[0], hi[0], ref[0], tol)
    e = jnp.concatenate([jnp.stack([lo[0], hi[0]]), jnp.where(jnp.concatenate([exists, exists]) & ok, t, lo[0])])
    # next cut above each one (sort-free, E is small); one sample strictly inside each gap,
    # as near ref_1 as that allows (feasibility is constant on the open gap)
    above = jnp.where(e[None, :] > e[:, None], e[None, :], jnp.inf)
    nxt = jnp.min(above, axis=1)
    nxt = jnp.where(jnp.isfinite(nxt), nxt, e)
    margin = 1e-3 * (nxt - e)
    return jnp.clip(ref[0], e + margin, nxt - margin)


def _ik_subproblems(lengths, lo, hi, theta0, P, ref, tol):
    """The two-joint IK sub-problems ``e^{i th_a} (u + e^{i (c + th_b)} w) = q`` of every pair
    of free joints (the others at ``theta0``) and, for 3 joints, of joints 2, 3 at each
    joint-1 sweep sample. Returns ``pairs, (q, u, w, duw, c) (R,), ia, ib (R,) static joint
    indices, samples (E,) or None``."""
    n = lengths.shape[0]
    pairs = list(itertools.combinations(range(n), 2))
    th = [theta0[i] for i in range(n)]
    rows = []  # per sub-problem: q, u, w, c, a, b  (a, b static joint indices)
    for a, b in pairs:
        p, phi = joint_base(lengths, th, a)
        c = sum((th[j] for j in range(a + 1, b)), jnp.zeros_like(lo[0]))
        rows.append(((P - p) * cis(-phi), link_chain(lengths, th, a, b), link_chain(lengths, th, b, n), c))
    q, u, w, c = (jnp.stack(x) for x in zip(*rows))
    duw = safe_arg(u * jnp.conj(w))
    ia = np.array([a for a, _ in pairs])
    ib = np.array([b for _, b in pairs])
    samples = None
    if n == 3:
        samples = _sweep_samples(lengths, lo, hi, P, ref, tol)
        m = samples.shape[0]
        q = jnp.concatenate([q, P * cis(-samples) - lengths[0]])
        u = jnp.concatenate([u, jnp.broadcast_to(real_to_complex(lengths[1]), (m,))])
        w = jnp.concatenate([w, jnp.broadcast_to(real_to_complex(lengths[2]), (m,))])
        c = jnp.concatenate([c, jnp.zeros((m,), lo.dtype)])
        # arg l2 - arg l3 = 0 for the sweep rows: computed once, not per target
        duw = jnp.concatenate([duw, jnp.zeros((m,), lo.dtype)])
        ia = np.concatenate([ia, np.ones(m, int)])
        ib = np.concatenate([ib, np.full(m, 2)])
    return pairs, (q, u, w, duw, c), ia, ib, samples


def _by_fault_code(blocked, theta0, pairs, ta, tb, score, samples):
    """The least-score solution of the sub-problems of the (traced) blocked set's fault code:
    ``(theta (J,), found)``; ``ta, tb, score (R, 2)``, rows as :func:`_ik_subproblems`."""
    n = theta0.shape[0]
    n_pairs = len(pairs)
    R = ta.shape[0]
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
    pairs, (q, u, w, duw, c), ia, ib, samples = _ik_subproblems(lengths, lo, hi, theta0, P, ref, tol)
    n_pairs = len(pairs)
    ta, tb, ok, resid = _ik2(q, u, w, duw, c, lo[ia], hi[ia], lo[ib], hi[ib], ref[ia], ref[ib], tol)  # (R, 2)
    hit = ok & (resid <= dtol)
    # least motion from ref over the free joints: the others sit at theta0 = ref
    motion = (ta - ref[ia][:, None]) ** 2 + (tb - ref[ib][:, None]) ** 2
    if n == 3:
        motion = motion.at[n_pairs:].add(((samples - ref[0]) ** 2)[:, None])
    score = jnp.where(hit, motion, jnp.inf)  # (R, 2)
    return _by_fault_code(blocked, theta0, pairs, ta, tb, score, samples)


def nearest_enumerated(
    lengths: jax.Array,
    lo: jax.Array,
    hi: jax.Array,
    blocked: jax.Array,
    theta0: jax.Array,
    target: jax.Array,
    ref: jax.Array,
    tol: float,
    dtol: float | jax.Array,
) -> NearestResult:
    """The nearest reachable point of one target by the generic enumeration (any 1 to 3
    joints): every candidate family of :func:`~jaxfdi.kinematics.geometry.joint_groups` and
    every two-joint IK sub-problem, the case of the (traced) blocked set selected by ``where``.

    The reference of :func:`~jaxfdi.kinematics.solver.nearest_one`, which uses it for arms of
    1 or 2 joints; for 3 joints :func:`~jaxfdi.kinematics.arm3.nearest_arm3` evaluates the same
    candidates with less work.

    Args:
      lengths, lo, hi: (J,) link lengths in m, joint limits in rad.
      blocked, theta0, ref: (J,) bool lock, blocking angles and reference angles (rad).
      target: (2,) in m.
      tol, dtol: angle tolerance (rad) and distance tolerance (m), see
        :func:`~jaxfdi.kinematics.geometry.tolerances`.
    Returns:
      :class:`~jaxfdi.kinematics.geometry.NearestResult` of one target (``point (2,)``,
      ``theta (J,)``, ``distance ()``, ``reachable ()``).
    """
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
