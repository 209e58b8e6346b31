"""Exact reachability and the exact nearest reachable point for a lock (step 4), on any
batch shape, plus fixed-size chunked versions for long lists of points.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi._validation import as_float_array, is_concrete
from jaxfdi.batching import map_chunks
from jaxfdi.core.arm import Arm
from jaxfdi.core.faults import Lock, validate_lock
from jaxfdi.kinematics.solver import MAX_JOINTS, NearestResult, nearest_one, tolerances, with_fixed_joints


def prepare_query(arm: Arm, lock: Lock, target, current):
    """Validates concrete inputs, picks the dtype, broadcasts the batch axes."""
    n = int(np.shape(arm.lengths)[-1])
    if not 1 <= n <= MAX_JOINTS:
        raise ValueError(f"the kinematics functions support arms of 1 to {MAX_JOINTS} joints, got {n}")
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
    blocked, theta0 = with_fixed_joints(blocked, jnp.asarray(lock.theta0, dtype), lo, hi)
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
    ang_tol, d_tol = tolerances(dtype)
    dtol = d_tol * jnp.maximum(jnp.sum(lengths), 1.0)
    return (lengths, lo, hi), args, batch, ang_tol, dtol


@functools.partial(jax.jit, static_argnums=(0, 3, 4))
def _batched_jit(fn, arm_arrays, args, batch, tol, dtol):
    one = lambda b, t0, p, r: fn(*arm_arrays, b, t0, p, r, tol, dtol)  # noqa: E731
    if batch == ():
        return one(*args)
    flat = [a.reshape((-1,) + a.shape[len(batch) :]) for a in args]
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
    arm_arrays, args, batch, tol, dtol = prepare_query(arm, lock, target, None)
    # the same compiled function as nearest_reachable (reachability needs its candidates anyway)
    return _batched(nearest_one, arm_arrays, args, batch, tol, dtol).reachable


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
    arm_arrays, args, batch, tol, dtol = prepare_query(arm, lock, target, current)
    return _batched(nearest_one, arm_arrays, args, batch, tol, dtol)


def nearest_chunked(arm, mask, theta0, points, current=None, size: int = 4096):
    """``nearest_reachable`` row by row in blocks of ``size`` rows: one compiled shape for
    any number of rows (``is_reachable`` is the same compiled function).

    Args: mask (M, J) bool, theta0 (M, J) rad, points (M, 2) m, current (M, J) rad or None
    (the middle of the limits). Returns numpy ``theta (M, J)``, ``reachable (M,)``,
    ``distance (M,)``."""
    M, J = len(points), np.shape(mask)[-1]
    if current is None:
        current = np.broadcast_to(0.5 * (np.asarray(arm.lower) + np.asarray(arm.upper)), (M, J))
    dt = np.float64 if jax.config.jax_enable_x64 else np.float32
    args = (np.asarray(mask, bool), np.asarray(theta0, dt), np.asarray(points, dt), np.asarray(current, dt))
    r = map_chunks(lambda a: nearest_reachable(arm, Lock(a[0], a[1]), a[2], a[3]), args, size)
    return r.theta, r.reachable, r.distance


def reachable_chunked(arm, mask, theta0, points):
    """Exact reachability of ``points (M, 2)`` for locks ``mask, theta0 (M, J)``: (M,) bool."""
    return nearest_chunked(arm, mask, theta0, points)[1]
