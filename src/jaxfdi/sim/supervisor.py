"""Fault-tolerant command synthesis: the paper's steps 1-4 inside the batched simulation.

On isolation the supervisor takes the estimated blocking positions, checks whether the target
lies in the fault zone (exact), and either re-plans the healthy joints with a fresh quintic
move from the current set point, or raises "can't reach the final position" and moves to the
exact nearest reachable point. It runs at its own period at the batch level of the scan,
re-planning only the scenarios whose isolated set changed, in fixed-size slots.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from numpy.typing import ArrayLike

from jaxfdi.core.arm import Arm
from jaxfdi.core.control import quintic_coefficients, quintic_eval
from jaxfdi.core.faults import Lock
from jaxfdi.kinematics.reach import nearest_reachable

CANT_REACH = "can't reach the final position"


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Supervisor:
    """Settings of the fault-tolerant supervisor.

    Attributes:
      speed: () mean joint speed of a re-planned move in rad/s (the slowest joint sets the
        duration ``max_i |delta theta_i| / speed``).
      min_duration: () shortest re-planned move in s.
      rigid_min_duration: () shortest re-planned move on the coupled rigid arm in s (the longer
        of it and ``min_duration`` applies there; ``for_plant``). The PI loops of the coupled
        arm are lightly damped (with J3 blocked, a J1-J2 mode near 17 rad/s whose damping
        ratio falls to 0.14 in stretched poses, against 0.31-0.38 for the servos): a 0.25 s
        quintic excites it (tracking errors 0.18 rad at the 90th percentile) and it decays at
        only 2.5-3 /s: still over 1 mm at the tip 1.5 s after the move. At 0.6 s the errors
        are 0.05 rad and the arm is settled (0.15 mrad) at the end of a 3 s horizon.
      period: static, samples between supervisor ticks (10 = every 10 ms at Ts = 1 ms).
      slots: static, re-plans computed per tick and device (0: automatic, 1/64 of the local
        batch and at least 16); scenarios beyond it wait for the next tick. More slots cost
        more per step; too few queue re-plans and delay recoveries (docs/performance.md has a
        past measurement on the demo batch).
    """

    speed: jax.Array = 2.5
    min_duration: jax.Array = 0.25
    rigid_min_duration: jax.Array = 0.6
    period: int = dataclasses.field(default=10, metadata=dict(static=True))
    slots: int = dataclasses.field(default=0, metadata=dict(static=True))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Plan:
    """The move a scenario is following (one scenario; (B, ...) in a batch).

    Attributes:
      coeffs: the quintic move's ``(c0, ..., c5)``, each (J,) rad (``quintic_coefficients``:
        from the start, the set point's velocity and acceleration at ``t0``, zero for the
        scenario's own move, which starts at rest, and the goal), computed once per move.
      t0, duration: () s of the quintic move.
      mask: (J,) the isolated set the plan was made for (all False: the original plan).
      count: () int, number of re-plans.
      unreachable: () bool, the alarm "can't reach the final position" is raised.
    """

    coeffs: tuple
    t0: jax.Array
    duration: jax.Array
    mask: jax.Array
    count: jax.Array
    unreachable: jax.Array


# ``scenario`` is a ``jaxfdi.sim.records.Scenario``, not imported: records imports this module
def initial_plan(scenario: Any) -> Plan:
    """The scenario's own move (unbatched scenario: ``theta_start``, ``theta_goal`` (J,) rad,
    ``move_start``, ``move_duration`` () s)."""
    zeros = jnp.zeros_like(scenario.theta_start)
    return Plan(
        coeffs=quintic_coefficients(scenario.theta_start, zeros, zeros, scenario.theta_goal, scenario.move_duration),
        t0=scenario.move_start,
        duration=scenario.move_duration,
        mask=jnp.zeros(scenario.theta_start.shape, bool),
        count=jnp.asarray(0, jnp.int32),
        unreachable=jnp.asarray(False),
    )


def for_plant(sup: Supervisor, servo: bool) -> Supervisor:
    """The settings the re-plans use on a plant (``servo`` static: the decoupled servos, else
    the coupled rigid arm, whose moves last at least ``rigid_min_duration`` too)."""
    if servo:
        return sup
    return dataclasses.replace(sup, min_duration=jnp.maximum(sup.min_duration, sup.rigid_min_duration))


def setpoint(plan: Plan, t: ArrayLike, derivatives: bool = False, joints_first: bool = False) -> jax.Array | tuple[jax.Array, jax.Array, jax.Array]:
    """Set points ``v (J,)`` in rad of a plan at time ``t`` s (with ``derivatives``, also
    their velocity and acceleration); ``joints_first`` for a plan in the lane layout
    (coefficients (J, B), times (B,))."""
    return quintic_eval(plan.coeffs, plan.t0, plan.duration, t, derivatives, joints_first)


def replan(arm: Arm, sup: Supervisor, plan: Plan, isolated: jax.Array, theta0_hat: jax.Array, y: jax.Array, target: jax.Array, t: ArrayLike) -> Plan:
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
    duration = jnp.maximum(sup.min_duration, jnp.max(jnp.abs(goal - start)) / sup.speed).astype(y.dtype)
    return Plan(
        coeffs=quintic_coefficients(start, jnp.where(isolated, 0.0, vel), jnp.where(isolated, 0.0, acc), goal, duration),
        t0=jnp.asarray(t, y.dtype),
        duration=duration,
        mask=isolated,
        count=plan.count + 1,
        unreachable=~best.reachable,
    )


def supervise(
    arm: Arm, sup: Supervisor, plans: Plan, isolated: jax.Array, theta0_hat: jax.Array, y: jax.Array, targets: jax.Array, t: ArrayLike
) -> tuple[Plan, jax.Array]:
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


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SupervisorOutcome:
    """Where each scenario ended and what the supervisor did (leading batch axis ``B`` when
    batched). Distances in m, angles in rad, times in s, ``nan`` where a value does not apply.

    Attributes:
      final_theta: (B, J) true joint angles at the end.
      final_tip: (B, 2) tip position at the end, m.
      final_tip_error: (B,) distance from the target tip (the goal's tip), m.
      optimal_tip_error: (B,) exact nearest distance to the target with the truly blocked
        joints (``k = 1``) at their true blocking positions, m (0 when reachable); filled in
        with the supervisor on or by ``jaxfdi.with_optimal_error``, else nan.
      excess_error: (B,) ``final_tip_error - optimal_tip_error``, m.
      replanned: (B,) the supervisor re-planned at least once.
      alarm_unreachable: (B,) the alarm "can't reach the final position" was raised.
      truly_unreachable: (B,) ``optimal_tip_error`` above 0.1 mm (False while it is nan).
      alarm_correct: (B,) ``alarm_unreachable == truly_unreachable``.
      recovery_time: (B,) from onset to the end of the last re-planned move, s (nan if none).
      joint_motion: (B, J) total travel of each joint, rad.
    """

    final_theta: jax.Array
    final_tip: jax.Array
    final_tip_error: jax.Array
    optimal_tip_error: jax.Array
    excess_error: jax.Array
    replanned: jax.Array
    alarm_unreachable: jax.Array
    truly_unreachable: jax.Array
    alarm_correct: jax.Array
    recovery_time: jax.Array
    joint_motion: jax.Array


def outcome(
    plan: Plan,
    *,
    final_theta: jax.Array,
    final_tip: jax.Array,
    goal_tip: jax.Array,
    optimal_error: jax.Array,
    onset_time: jax.Array,
    motion: jax.Array,
    unreachable_tol: float = 1e-4,
) -> SupervisorOutcome:
    """One scenario's ``SupervisorOutcome`` from its final plan and pose (unbatched):
    ``final_theta`` (J,) rad, ``final_tip`` and ``goal_tip`` (2,) m, ``optimal_error`` () m,
    ``onset_time`` () s, ``motion`` (J,) rad of joint travel; ``unreachable_tol`` in m.

    ``optimal_error`` (m) may be nan: ``with_optimal_error`` fills it in for plain runs.
    """
    final_error = jnp.linalg.norm(final_tip - goal_tip)
    truly_unreachable = optimal_error > unreachable_tol
    replanned = plan.count > 0
    nan = jnp.asarray(jnp.nan, final_tip.dtype)
    return SupervisorOutcome(
        final_theta=final_theta,
        final_tip=final_tip,
        final_tip_error=final_error,
        optimal_tip_error=optimal_error,
        excess_error=final_error - optimal_error,
        replanned=replanned,
        alarm_unreachable=plan.unreachable,
        truly_unreachable=truly_unreachable,
        alarm_correct=plan.unreachable == truly_unreachable,
        recovery_time=jnp.where(replanned, plan.t0 + plan.duration - onset_time, nan),
        joint_motion=motion,
    )
