"""Fault-tolerant command synthesis: the paper's steps 1-4 inside the batched simulation.

On isolation (step 3) the supervisor takes the estimated blocking positions (the measured
angles at isolation), checks whether the target tip lies in the fault zone of the isolated
joints (step 4, exact: ``workspace.nearest_reachable``), and

* if it does: re-plans the healthy joints to the IK solution nearest the current
  configuration, with a fresh quintic move that starts from the current set point, its
  velocity and its acceleration (no step or kink in the command: the FDI model sees a
  motion like the ones its thresholds were calibrated on);
* if it does not: raises the alarm "can't reach the final position" and moves to the
  exact nearest reachable point (ties broken by least joint motion).

It runs as a supervising computer at its own period (``Supervisor.period`` samples), at
the batch level of the scan: at a tick, the scenarios whose isolated set changed since their
last plan are gathered into ``slots`` fixed-size rows, re-planned, and scattered back; a tick
where no scenario needs a re-plan costs one reduction. Everything is pure JAX.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from .control import quintic_move
from .faults import Lock
from .workspace import nearest_reachable

CANT_REACH = "can't reach the final position"


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Supervisor:
    """Settings of the fault-tolerant supervisor.

    Attributes:
      speed: () mean joint speed of a re-planned move in rad/s (the slowest joint sets the
        duration ``max_i |delta theta_i| / speed``).
      min_duration: () shortest re-planned move in s.
      period: static, samples between supervisor ticks (10 = every 10 ms at Ts = 1 ms).
      slots: static, re-plans computed per tick and device (0: automatic, 1/64 of the local
        batch and at least 16); scenarios beyond it wait for the next tick. Measured on the
        demo batch (2 x 2048 scenarios): 32 slots cost 18 % per step and delay no recovery;
        16 cost 12 % but queue re-plans (+0.27 s mean recovery); 128 cost 65 %.
    """

    speed: jax.Array = 2.5
    min_duration: jax.Array = 0.25
    period: int = dataclasses.field(default=10, metadata=dict(static=True))
    slots: int = dataclasses.field(default=0, metadata=dict(static=True))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Plan:
    """The move a scenario is following (one scenario; (B, ...) in a batch).

    Attributes:
      start, goal: (J,) joint angles in rad; t0, duration: () s of the quintic move.
      rate, accel: (J,) set-point velocity (rad/s) and acceleration (rad/s^2) at ``t0``
        (zero for the scenario's own move, which starts at rest).
      mask: (J,) the isolated set the plan was made for (all False: the original plan).
      count: () int, number of re-plans.
      unreachable: () bool, the alarm "can't reach the final position" is raised.
    """

    start: jax.Array
    rate: jax.Array
    accel: jax.Array
    goal: jax.Array
    t0: jax.Array
    duration: jax.Array
    mask: jax.Array
    count: jax.Array
    unreachable: jax.Array


def initial_plan(scenario) -> Plan:
    """The scenario's own move (unbatched scenario)."""
    zeros = jnp.zeros_like(scenario.theta_start)
    return Plan(
        start=scenario.theta_start,
        rate=zeros,
        accel=zeros,
        goal=scenario.theta_goal,
        t0=scenario.move_start,
        duration=scenario.move_duration,
        mask=jnp.zeros(scenario.theta_start.shape, bool),
        count=jnp.asarray(0, jnp.int32),
        unreachable=jnp.asarray(False),
    )


def setpoint(plan: Plan, t, derivatives: bool = False):
    """Set points ``v (J,)`` in rad of a plan at time ``t`` s (with ``derivatives``, also
    their velocity and acceleration)."""
    return quintic_move(plan.start, plan.rate, plan.accel, plan.goal, plan.t0, plan.duration, t, derivatives)


def replan(arm, sup: Supervisor, plan: Plan, isolated, theta0_hat, y, target, t) -> Plan:
    """Steps 3-4 for one scenario: a new plan from the isolated set (J,) bool, the estimated
    blocking positions (J,), the measured angles ``y`` (J,) and the target tip (2,) at time ``t``.

    The IK solution nearest the measured configuration is the goal; the healthy joints'
    move starts from the old plan's set point, velocity and acceleration at ``t``, the
    isolated joints are held at their estimated blocking positions."""
    lo = jnp.asarray(arm.lower, y.dtype)
    hi = jnp.asarray(arm.upper, y.dtype)
    current = jnp.clip(y, lo, hi)
    theta0 = jnp.clip(jnp.where(isolated, theta0_hat, current), lo, hi)
    best = nearest_reachable(arm, Lock(isolated, theta0), target, current)
    goal = jnp.where(isolated, theta0, best.theta)
    pos, vel, acc = setpoint(plan, t, derivatives=True)
    start = jnp.where(isolated, theta0, pos)
    duration = jnp.maximum(sup.min_duration, jnp.max(jnp.abs(goal - start)) / sup.speed)
    return Plan(
        start=start,
        rate=jnp.where(isolated, 0.0, vel),
        accel=jnp.where(isolated, 0.0, acc),
        goal=goal,
        t0=jnp.asarray(t, y.dtype),
        duration=duration.astype(y.dtype),
        mask=isolated,
        count=plan.count + 1,
        unreachable=~best.reachable,
    )


def supervise(arm, sup: Supervisor, plans: Plan, isolated, theta0_hat, y, targets, t):
    """One supervisor tick over a local batch of ``b`` scenarios.

    Args:
      plans: batched ``Plan`` (b, ...); isolated: (b, J) joints in alarm; theta0_hat: (b, J);
      y: (b, J) measured angles; targets: (b, 2) target tips in m; t: () time of the next sample.
    Returns:
      ``(plans, replanned (b,) bool)``.
    """
    b = y.shape[0]
    needs = jnp.any(isolated != plans.mask, axis=-1)
    slots = sup.slots if sup.slots > 0 else min(b, max(16, b // 64))

    def tick(plans):
        idx = jnp.nonzero(needs, size=slots, fill_value=b)[0]
        rows = jnp.minimum(idx, b - 1)
        take = lambda x: x[rows]  # noqa: E731
        new = jax.vmap(replan, in_axes=(None, None, 0, 0, 0, 0, 0, None))(
            arm, sup, jax.tree_util.tree_map(take, plans), isolated[rows], theta0_hat[rows], y[rows], targets[rows], t
        )
        put = lambda old, upd: old.at[idx].set(upd, mode="drop")  # noqa: E731  (idx == b: no row)
        done = jnp.zeros(b, bool).at[idx].set(True, mode="drop")
        return jax.tree_util.tree_map(put, plans, new), done

    return jax.lax.cond(jnp.any(needs), tick, lambda p: (p, jnp.zeros(b, bool)), plans)
