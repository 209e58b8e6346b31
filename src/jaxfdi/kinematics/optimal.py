"""The gradient route to a nearest reachable point: projected Adam (optax) and a Newton
polish over the free joints, for criteria with no closed form.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxfdi._validation import check_positive_int
from jaxfdi.core.arm import Arm, forward_kinematics
from jaxfdi.core.faults import Lock
from jaxfdi.kinematics.geometry import NearestResult
from jaxfdi.kinematics.reach import prepare_query


def distance_criterion(tip, theta, target):
    """Squared tip-target distance in m^2 (same minimiser as the distance, smooth at 0)."""
    return jnp.sum((tip - target) ** 2)


def motion_criterion(weight: float, current):
    """``|tip - target|^2 + weight |theta - current|^2``: reach while moving the joints little."""

    def criterion(tip, theta, target):
        return jnp.sum((tip - target) ** 2) + weight * jnp.sum((theta - current) ** 2)

    return criterion


def _projected_adam(loss, opt, th, lo, hi, steps):
    """``steps`` Adam steps on ``loss`` from ``th (J,)`` rad, each projected onto ``[lo, hi]``."""
    state = opt.init(th)

    def step(carry, _):
        th, state = carry
        g = jax.grad(loss)(th)
        upd, state = opt.update(g, state, th)
        th = jnp.clip(optax.apply_updates(th, upd), lo, hi)  # projection onto the box
        return (th, state), None

    (th, _), _ = jax.lax.scan(step, (th, state), None, length=steps)
    return th


def _newton_polish(loss, th, blocked, lo, hi, steps):
    """``steps`` projected, regularised Newton steps on ``loss`` from ``th (J,)`` rad over the
    joints that are free and not pushed against a limit (Adam alone crawls where the arm is
    nearly stretched); a step is taken only where it lowers ``loss``."""
    n = th.shape[0]
    dtype = lo.dtype

    def polish(th, _):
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

    th, _ = jax.lax.scan(polish, th, None, length=steps)
    return th


def _checked_arm(lengths, lo, hi) -> Arm:
    """An ``Arm`` of arrays already checked (no re-validation under tracing)."""
    arm_like = Arm.__new__(Arm)
    object.__setattr__(arm_like, "lengths", lengths)
    object.__setattr__(arm_like, "lower", lo)
    object.__setattr__(arm_like, "upper", hi)
    return arm_like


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

    n_starts = check_positive_int("n_starts", n_starts)
    steps = check_positive_int("steps", steps)
    criterion = distance_criterion if criterion is None else criterion
    arm_arrays, (blocked, theta0, target_b, _), batch, _, _ = prepare_query(arm, lock, target, None)
    lengths, lo, hi = arm_arrays
    n = lengths.shape[0]
    dtype = lo.dtype
    schedule = optax.cosine_decay_schedule(learning_rate, steps, alpha=1e-3)
    opt = optax.adam(schedule)
    key = jax.random.PRNGKey(seed)

    def one(blocked, theta0, tgt, key):
        u = jax.random.uniform(key, (n_starts, n), dtype)
        u = u.at[0].set(0.5)
        starts = lo[None, :] + (hi - lo)[None, :] * u

        def full(th):
            return jnp.where(blocked, theta0, th)

        def loss(th):
            th = full(th)
            return criterion(forward_kinematics(arm_like, th), th, tgt)

        def run(th):
            th = _projected_adam(loss, opt, th, lo, hi, steps)
            th = _newton_polish(loss, th, blocked, lo, hi, polish_steps)
            return full(th), loss(th)

        ths, vals = jax.vmap(run)(starts)
        th = ths[jnp.argmin(vals)]
        tip = forward_kinematics(arm_like, th)
        d = jnp.sqrt(jnp.sum((tip - tgt) ** 2))
        return NearestResult(tip, th, d, d <= 1e-6)

    arm_like = _checked_arm(lengths, lo, hi)
    if batch == ():
        return one(blocked, theta0, target_b, key)
    size = int(np.prod(batch))
    keys = jax.random.split(key, size)
    flat = [a.reshape((size,) + a.shape[len(batch) :]) for a in (blocked, theta0, target_b)]
    out = jax.vmap(one)(*flat, keys)
    return jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]), out)
