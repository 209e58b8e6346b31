"""Fault zones: the circular arcs that bound the tip's reachable set for a lock (fig. 4,
step 1), their joint states, and samples along them that say which lie on the border.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi._validation import check_positive_int
from jaxfdi.core.arm import Arm
from jaxfdi.core.faults import Lock, validate_lock
from jaxfdi.kinematics.geometry import MAX_JOINTS, TWO_PI, group_chain, joint_groups, safe_abs, safe_arg, tip_point, tolerances, with_fixed_joints
from jaxfdi.kinematics.reach import is_reachable

# Joint states in :class:`ZoneArcs.status` (why an arc exists).
BLOCKED, AT_LOWER, AT_UPPER, MOVING, STRAIGHT, FOLDED = range(6)


STATUS_NAMES = ("blocked", "at lower limit", "at upper limit", "moving", "straight", "folded back")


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
    blocked, theta0 = with_fixed_joints(blocked, theta0.astype(dtype), lo, hi)
    tol, _ = tolerances(dtype)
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
        for interior, combos, folds in joint_groups(n):
            th, valid, p, phi, w = group_chain(lengths, lo, hi, blocked, theta0, ref, tol, interior, combos, folds)
            K = combos.shape[0]
            status = [jnp.where(blocked[i], BLOCKED, jnp.where(combos[:, i] == 0, AT_LOWER, AT_UPPER)) for i in range(n)]
            if interior:
                i1 = interior[0]
                th[i1] = jnp.broadcast_to(lo[i1], (K,))
                status[i1] = jnp.full((K,), MOVING)
                for j, m in enumerate(interior[1:]):
                    status[m] = jnp.where(folds[:, j] > 0, STRAIGHT, FOLDED)
                center = jnp.stack([jnp.real(p), jnp.imag(p)], -1)
                radius = safe_abs(w)
                start = phi + lo[i1] + safe_arg(w)
                span = jnp.broadcast_to(jnp.minimum(hi[i1] - lo[i1], TWO_PI), (K,))
            else:
                tip = tip_point(lengths, jnp.stack(th, -1))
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
    t = arcs.start[:, None] + arcs.span[:, None] * jnp.linspace(0.0, 1.0, n_samples)[None, :]
    dirs = jnp.stack([jnp.cos(t), jnp.sin(t)], -1)
    pts = arcs.center[:, None, :] + arcs.radius[:, None, None] * dirs
    inner = is_reachable(arm, lock, pts - offset * dirs)
    outer = is_reachable(arm, lock, pts + offset * dirs)
    point_arc = arcs.radius[:, None] <= 0
    on = arcs.valid[:, None] & jnp.where(point_arc, True, inner != outer)
    return pts, on, arcs


def border_arc_indices(arcs, on) -> list[int]:
    """Indices of the distinct valid arcs with border samples; corner points only when no
    proper arc is left (every joint blocked). ``on``: (A, n) from ``border_samples``."""
    on = np.asarray(on)
    valid = np.asarray(arcs.valid) & on.any(axis=1)
    radius = np.asarray(arcs.radius)
    keys, out = set(), []
    proper = valid & (radius > 0) & (on.sum(axis=1) >= 3)  # not just an end touching a corner
    for a in np.flatnonzero(proper if proper.any() else valid):
        # a fold at a limit repeats the limit's arc: same circle, same span
        key = tuple(np.round(np.concatenate([np.asarray(arcs.center[a]), [radius[a], float(arcs.start[a]) % (2 * np.pi), float(arcs.span[a])]]), 9))
        if key not in keys:
            keys.add(key)
            out.append(int(a))
    return out
