"""The inverse-kinematics sub-problems of the element-wise 3-joint solver
(:mod:`jaxfdi.kinematics.arm3`): the two-joint closed-form solve of a stack of sub-problems,
the joint-1 sweep samples of the redundant (three free joints) case and its least-motion
solution, the first-best selection among options, and the compaction that solves only the
fault-free targets of a block.

Complex numbers are ``(x, y)`` pairs of arrays (:mod:`jaxfdi.kinematics.pairs`), lengths in m
and angles in rad, the batch of targets as the innermost axes.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi import fusion
from jaxfdi.fastmath import acos, sort_values, sqrt0
from jaxfdi.kinematics.geometry import wrap_clip
from jaxfdi.kinematics.pairs import Pair, arg, cis_xy, mul, mul_conj, norm, r2, sel, stack_pairs

COMPACT_MIN = 256  # targets per block from which the fault-free ones are solved apart


def first_best(options: Sequence[tuple]) -> tuple[jax.Array, ...]:
    """``argmin`` over options ``(ok, score, values)`` offered in order, element-wise: the
    values of the first least score among the ok ones (``options[0]``'s values if none is ok).

    ``ok`` bool and ``score`` (e.g. rad^2) arrays of the batch shape, ``values`` a tuple of
    arrays of that shape (the same count in every option). Returns that many arrays.
    """
    best = jnp.full(jnp.shape(options[0][1]), jnp.inf, options[0][1].dtype)
    index = jnp.zeros(jnp.shape(best), best.dtype)
    for k, (ok, score, _) in enumerate(options):
        better = ok & (score < best)
        best = jnp.where(better, score, best)
        index = jnp.where(better, k, index)
    (index,) = fusion.keep(index)
    values = list(options[0][2])
    for k, (_, _, vals) in enumerate(options[1:], 1):
        hot = index == k
        values = [jnp.where(hot, v, old) for v, old in zip(vals, values)]
    return fusion.keep(*values)


def ik_rows(q: Pair, u: Pair, w: Pair, rot_duw: Pair, duw, c, rot_c: Pair, lim_a: tuple, lim_b: tuple, ref_a, ref_b, tol: float, dtol) -> tuple[jax.Array, ...]:
    """Two free joints a < b, element-wise, both elbows at once: ``e^{i th_a} (u + e^{i (c +
    th_b)} w) = q``.

    Complex values are pairs of arrays ``(R, ...)`` (one row per sub-problem; ``q, u, w`` in
    m); ``rot_duw = e^{i duw}`` (duw = arg u - arg w, rad), ``rot_c = e^{i c}`` (c in rad),
    ``lim_a, lim_b`` = ``(lo, hi, e^{i lo}, e^{i hi})`` of each joint (rad, pairs), ``ref_a,
    ref_b`` the reference angles (rad), ``tol`` rad and ``dtol`` m. The rotation of joint b
    comes from the law of cosines (or from the limit it is clipped to) and the residual from
    the lengths (or from the limit of joint a), so no sine or cosine is evaluated here.
    Returns ``th_a, th_b`` (rad), ``hit`` (bool) and ``motion`` (rad^2, squared distance of
    the angles from the references), each of shape ``(2, R, ...)`` (elbow sign +1, -1).
    """

    def up(v):  # (R, ...) -> (1, R, ...) against the elbow axis; scalars stay
        return v[None] if jnp.ndim(v) > 0 else v

    def cup(z):
        return (up(z[0]), up(z[1]))

    q, u, w, rot_duw, rot_c = (cup(z) for z in (q, u, w, rot_duw, rot_c))
    duw, c, ref_a, ref_b = (up(v) for v in (duw, c, ref_a, ref_b))
    lo_a, hi_a, cis_lo_a, cis_hi_a = up(lim_a[0]), up(lim_a[1]), cup(lim_a[2]), cup(lim_a[3])
    lo_b, hi_b, cis_lo_b, cis_hi_b = up(lim_b[0]), up(lim_b[1]), cup(lim_b[2]), cup(lim_b[3])
    nu, nw, nq2 = norm(u), norm(w), r2(q)
    den = 2 * nu * nw
    ok_den = den != 0
    cosv = jnp.where(ok_den, (nq2 - nu * nu - nw * nw) / jnp.where(ok_den, den, 1.0), 0.0)
    cc = jnp.clip(cosv, -1.0, 1.0)
    inside = jnp.abs(cc) < 1
    x = jnp.where(inside, acos(jnp.where(inside, cc, 0.0)), jnp.where(cc > 0, 0.0, np.pi))
    (x,) = fusion.keep(x)
    sn = sqrt0(1 - cc * cc)
    in_domain = jnp.abs(cosv) <= 1 + 10 * tol
    nq = sqrt0(nq2)
    sgn = jnp.asarray([1.0, -1.0], x.dtype).reshape((2,) + (1,) * (x.ndim - 1))
    tb, ok_b, b_lo, b_hi = wrap_clip(sgn * x + duw - c, lo_b, hi_b, ref_b, tol)
    free_rot = mul((jnp.broadcast_to(cc, tb.shape), sgn * sn), rot_duw)  # e^{i (s x + duw)}
    rot = sel(b_lo, mul(rot_c, cis_lo_b), sel(b_hi, mul(rot_c, cis_hi_b), free_rot))
    rw = mul(rot, w)
    vx, vy, tb, ok_b = fusion.keep(u[0] + rw[0], u[1] + rw[1], tb, ok_b & in_domain)
    v = (vx, vy)
    (raw,) = fusion.keep(arg(mul_conj(q, v)))
    ta, ok_a, a_lo, a_hi = wrap_clip(raw, lo_a, hi_a, ref_a, tol)
    ta, ok_a, clipped = fusion.keep(ta, ok_a, a_lo | a_hi)
    at_lo = ta <= lo_a
    tipv = mul((jnp.where(at_lo, cis_lo_a[0], cis_hi_a[0]), jnp.where(at_lo, cis_lo_a[1], cis_hi_a[1])), v)
    resid = jnp.where(clipped, norm((tipv[0] - q[0], tipv[1] - q[1])), jnp.abs(norm(v) - nq))
    hit = ok_a & ok_b & (resid <= jnp.broadcast_to(dtol, resid.shape))
    return fusion.keep(ta, tb, hit, (ta - ref_a) ** 2 + (tb - ref_b) ** 2)


def _sweep_samples(lengths, l0, l1, l2, lo, hi, cis_lo, cis_hi, norm_p, arg_p, ref0, tol):
    """The 14 joint-1 samples of the redundant case, element-wise (one per gap of constant
    feasibility of the joints-2, 3 sub-problem, nearest ``ref0``; see the enumeration's
    sweep samples in :mod:`jaxfdi.kinematics.enumeration`), a sorting network finding each
    cut's next cut above. Returns (14, ...) in rad."""
    # the circles scale with the target's similarity factor (``l0, l1, l2`` scaled, ``lengths``
    # not); their directions do not depend on it (a power of two)
    C = [(l0, 0.0 * l0)] * 4 + [(l0 + l1 * cis_lo[0][1], l1 * cis_lo[1][1]), (l0 + l1 * cis_hi[0][1], l1 * cis_hi[1][1])]
    rho = [norm((l1 + l2 * cis_lo[0][2], l2 * cis_lo[1][2])), norm((l1 + l2 * cis_hi[0][2], l2 * cis_hi[1][2])), l1 + l2, jnp.abs(l1 - l2), l2, l2]
    cx, cy = stack_pairs(C)
    rho = jnp.stack(rho)
    unscaled = [(lengths[0] + lengths[1] * cis_lo[0][1], lengths[1] * cis_lo[1][1]), (lengths[0] + lengths[1] * cis_hi[0][1], lengths[1] * cis_hi[1][1])]
    arg_c = jnp.concatenate([jnp.zeros((4,), cis_lo[0].dtype), arg(stack_pairs(unscaled))])
    arg_c = arg_c.reshape(arg_c.shape + (1,) * norm_p.ndim)
    nc = sqrt0(cx * cx + cy * cy)
    nP = norm_p[None]
    den = 2 * nP * nc
    ok_den = den != 0
    k = jnp.where(ok_den, (nP * nP + nc * nc - rho * rho) / jnp.where(ok_den, den, 1.0), 0.0)
    exists = (jnp.abs(k) <= 1) & (nP * nc > 0)
    kc = jnp.clip(k, -1.0, 1.0)
    inside = jnp.abs(kc) < 1
    (x,) = fusion.keep(jnp.where(inside, acos(jnp.where(inside, kc, 0.0)), jnp.where(kc > 0, 0.0, np.pi)))
    t = arg_p[None] - arg_c
    val, ok = wrap_clip(jnp.concatenate([t + x, t - x]), lo[0], hi[0], ref0, tol)[:2]
    (cuts,) = fusion.keep(jnp.where(jnp.concatenate([exists, exists]) & ok, val, lo[0]))
    lo0 = jnp.broadcast_to(lo[0], norm_p.shape).astype(norm_p.dtype)
    hi0 = jnp.broadcast_to(hi[0], norm_p.shape).astype(norm_p.dtype)
    e = fusion.keep(*([lo0] + sort_values(list(cuts)) + [hi0]))  # every cut lies in [lo0, hi0]
    nxt = [None] * len(e)
    nxt[-1] = e[-1]
    for i in range(len(e) - 2, -1, -1):
        nxt[i] = jnp.where(e[i + 1] > e[i], e[i + 1], nxt[i + 1])
    e, nxt = jnp.stack(e), jnp.stack(nxt)
    margin = 1e-3 * (nxt - e)
    return fusion.keep(jnp.clip(jnp.broadcast_to(ref0, e.shape), e + margin, nxt - margin))[0]


def sweep_ik(consts: tuple, px, py, norm_p, arg_p, ref0, ref1, ref2, inv) -> tuple[tuple[jax.Array, jax.Array, jax.Array], jax.Array]:
    """The redundant (three free joints) IK element-wise: the least-motion solution over the
    joint-1 sweep samples, joints 2, 3 by :func:`ik_rows` at each.

    Args:
      consts: ``(lengths, lo, hi, cis_lo, cis_hi, tol, dtol)``: the arm's (3,) arrays (m,
        rad), ``e^{i lo}``, ``e^{i hi}`` as pairs of (3,) arrays, tolerances (rad, m).
      px, py, norm_p, arg_p: the scaled target (m), its norm (m) and angle (rad), ``(...)``.
      ref0, ref1, ref2: reference angles (rad), ``(...)``.
      inv: ``(...)`` the inverse of the target's similarity scale.
    Returns:
      ``(theta 3-tuple of (...) arrays in rad, hit (...) bool)``.
    """
    lengths, lo, hi, cis_lo, cis_hi, tol, dtol = consts
    l0, l1, l2 = (lengths[i] * inv for i in range(3))
    dtol = dtol * inv
    one = jnp.ones_like(px)
    zero = jnp.zeros_like(px)
    samples = _sweep_samples(lengths, l0, l1, l2, lo, hi, cis_lo, cis_hi, norm_p, arg_p, ref0, tol)
    m = samples.shape[0]
    rs = fusion.keep(*cis_xy(samples))
    qs = mul_conj((px[None], py[None]), rs)

    def rows(v):
        return jnp.broadcast_to(v, (m,) + px.shape)

    def crows(z):
        return (rows(z[0]), rows(z[1]))

    lim1 = (lo[1], hi[1], (cis_lo[0][1], cis_lo[1][1]), (cis_hi[0][1], cis_hi[1][1]))
    lim2 = (lo[2], hi[2], (cis_lo[0][2], cis_lo[1][2]), (cis_hi[0][2], cis_hi[1][2]))
    ta, tb, hit, motion = ik_rows(
        (qs[0] - l0[None], qs[1]),
        crows((l1, zero)),
        crows((l2, zero)),
        crows((one, zero)),
        0.0,
        0.0,
        crows((one, zero)),
        lim1,
        lim2,
        rows(ref1),
        rows(ref2),
        tol,
        dtol,
    )
    motion = motion + ((samples - ref0[None]) ** 2)[None]
    options = [(hit[e, r], motion[e, r], (samples[r], ta[e, r], tb[e, r])) for r in range(m) for e in range(2)]
    hit_any = functools.reduce(jnp.logical_or, [o[0] for o in options])
    return first_best(options), hit_any


def compacted(mask: jax.Array, fn: Callable, args: tuple) -> tuple[tuple[jax.Array, jax.Array, jax.Array], jax.Array]:
    """``fn(*args)`` where ``mask`` (B,) holds (other lanes: unspecified values).

    When at most ``B / 8 + B / 32`` lanes are set (a mixed batch: 1 in 8 fault matrices is
    fault-free), they are gathered into that many lanes, solved there and scattered back by
    a gather; otherwise every lane is solved. ``fn`` maps (B,)-arrays ``args`` to ``(3-tuple
    of arrays, flag array)`` of the same shape; the values keep their units.
    """
    B = mask.shape[0]
    cap = B // 8 + B // 32
    rank = jax.lax.associative_scan(jnp.add, mask.astype(jnp.int32))  # inclusive
    slot = jnp.where(mask, rank - 1, cap)

    def pack(vals, flag):
        return jnp.stack(list(vals) + [flag.astype(vals[0].dtype)])

    def few(_):
        order = jnp.zeros((cap,), jnp.int32).at[slot].set(jnp.arange(B, dtype=jnp.int32), mode="drop")
        out = pack(*fn(*(jnp.take(a, order) for a in args)))
        return jnp.take(out, jnp.minimum(slot, cap - 1), axis=1)

    def every(_):
        return pack(*fn(*args))

    out = jax.lax.cond(rank[-1] <= cap, few, every, None)
    return (out[0], out[1], out[2]), out[3] > 0.5
