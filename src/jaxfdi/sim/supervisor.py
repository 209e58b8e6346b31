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
from jaxfdi.kinematics.table import ZoneTable, table_nearest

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
      probe: () rad, amplitude of the triangle wave added to a locked joint's set point so that a jam
        that clears shows (the joint then follows it: its reading swings by more than the
        amplitude, peak to peak, and the supervisor releases the lock and re-plans with the
        joint back in use); 0 turns it off (a jammed joint cannot follow: its reading moves
        by the encoder noise only).
      probe_period: () s, period of that wave (a triangle: no sine to compute per sample,
        which on CPU is a library call per number).
      period: static, samples between supervisor ticks (10 = every 10 ms at Ts = 1 ms).
      slots: static, re-plans computed per tick and device (0: automatic, 1/64 of the local
        batch and at least 16); scenarios beyond it wait for the next tick. More slots cost
        more per step; too few queue re-plans and delay recoveries (docs/performance.md has a
        past measurement on the demo batch).
      inline: static. False (default): the exact solver is a program of its own, run between
        segments of the scan that end at the ticks asking for re-plans
        (``jaxfdi.sim.segments``): the first call compiles about 2.5 times faster, and each
        such tick costs a return to the host. True: the solver inside the scan, one program
        for the whole horizon: slower to compile, faster per step when many ticks re-plan
        (long sweeps; docs/performance.md has both measured).
      ambiguous: static, what a diagnosis the outputs cannot settle does (``AMBIGUOUS``):
        ``"lock"`` (default) holds the joints whose ``x_c1`` alarmed at their estimated
        blocking angles and re-plans the others, as for an actuator; ``"stop"`` holds every
        joint where it is and raises the alarm; the arm then holds still (no ``probe``, so
        no jam is released either). With the encoders alone (fig. 2) every diagnosis is
        ambiguous (an actuator and an encoder fault look alike there).
      table: the paper's stored fault-zone database (step 1) to answer re-plans from, a
        :class:`~jaxfdi.kinematics.table.ZoneTable` of this arm, or None (default): the exact
        solver at every re-plan. Locks the table does not hold (two or more joints) go to the
        exact solver. Not with ``inline`` (the table is an argument of the solver program).
        docs/kinematics.md has what it costs and saves.
    """

    speed: jax.Array = 2.5
    min_duration: jax.Array = 0.25
    rigid_min_duration: jax.Array = 0.6
    probe: jax.Array = 0.01
    probe_period: jax.Array = 0.5
    period: int = dataclasses.field(default=10, metadata=dict(static=True))
    slots: int = dataclasses.field(default=0, metadata=dict(static=True))
    inline: bool = dataclasses.field(default=False, metadata=dict(static=True))
    ambiguous: str = dataclasses.field(default="lock", metadata=dict(static=True))
    table: ZoneTable | None = None


AMBIGUOUS = ("lock", "stop")  # the policies of Supervisor.ambiguous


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
      probe: (J,) rad, amplitude of the probe on the locked joints (``Supervisor.probe``; 0
        on the others and in the scenario's own move).
      probe_rate: () 1/s, its frequency.
    """

    coeffs: tuple
    t0: jax.Array
    duration: jax.Array
    mask: jax.Array
    count: jax.Array
    unreachable: jax.Array
    probe: jax.Array
    probe_rate: jax.Array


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
        probe=zeros,
        probe_rate=jnp.zeros((), zeros.dtype),
    )


def for_plant(sup: Supervisor, servo: bool) -> Supervisor:
    """The settings the re-plans use on a plant (``servo`` static: the decoupled servos, else
    the coupled rigid arm, whose moves last at least ``rigid_min_duration`` too)."""
    if servo:
        return sup
    return dataclasses.replace(sup, min_duration=jnp.maximum(sup.min_duration, sup.rigid_min_duration))


def setpoint(
    plan: Plan, t: ArrayLike, derivatives: bool = False, joints_first: bool = False, probe: bool = False
) -> jax.Array | tuple[jax.Array, jax.Array, jax.Array]:
    """Set points ``v (J,)`` in rad of a plan at time ``t`` s (with ``derivatives``, also
    their velocity and acceleration, of the move alone); ``joints_first`` for a plan in the
    lane layout (coefficients (J, B), times (B,)); ``probe`` (static) adds the locked joints'
    probe (``Supervisor.probe``, a triangle wave from 0 at the plan's start) to the positions."""
    out = quintic_eval(plan.coeffs, plan.t0, plan.duration, t, derivatives, joints_first)
    if not probe or derivatives:
        return out
    cycle = plan.probe_rate * (t - plan.t0) + 0.25
    wave = 1.0 - 4.0 * jnp.abs(cycle - jnp.floor(cycle) - 0.5)  # 0, up to 1, down to -1, ...
    return out + plan.probe * (wave if joints_first else wave[..., None])


def replan_query(arm: Arm, isolated: jax.Array, theta0_hat: jax.Array, y: jax.Array) -> tuple[Lock, jax.Array]:
    """Step 3's question for one scenario: the lock (the isolated set (J,) bool at its
    estimated blocking positions ``theta0_hat`` (J,) rad) and the configuration the nearest
    solution should stay close to (the measured angles ``y`` (J,) rad), both inside the limits."""
    lo = jnp.asarray(arm.lower, y.dtype)
    hi = jnp.asarray(arm.upper, y.dtype)
    current = jnp.clip(y, lo, hi)
    return Lock(isolated, jnp.clip(jnp.where(isolated, theta0_hat, current), lo, hi)), current


def replan_from(sup: Supervisor, plan: Plan, lock: Lock, theta: jax.Array, reachable: jax.Array, t: ArrayLike) -> Plan:
    """Step 4 for one scenario: the new plan from the exact nearest solution ``theta`` (J,) rad
    and its ``reachable`` flag for ``lock`` (``replan_query``), at time ``t`` s.

    The solution is the goal; the healthy joints' move starts from the old plan's set point,
    velocity and acceleration at ``t``, the isolated joints are held at their estimated
    blocking positions."""
    isolated, theta0 = lock.mask, lock.theta0
    goal = jnp.where(isolated, theta0, theta)
    pos, vel, acc = setpoint(plan, t, derivatives=True)
    start = jnp.where(isolated, theta0, pos)
    duration = jnp.maximum(sup.min_duration, jnp.max(jnp.abs(goal - start)) / sup.speed).astype(theta.dtype)
    return Plan(
        coeffs=quintic_coefficients(start, jnp.where(isolated, 0.0, vel), jnp.where(isolated, 0.0, acc), goal, duration),
        t0=jnp.asarray(t, theta.dtype),
        duration=duration,
        mask=isolated,
        count=plan.count + 1,
        unreachable=~reachable,
        probe=jnp.where(isolated, sup.probe, 0.0).astype(theta.dtype),
        probe_rate=(1.0 / sup.probe_period).astype(theta.dtype),
    )


def replan(arm: Arm, sup: Supervisor, plan: Plan, isolated: jax.Array, theta0_hat: jax.Array, y: jax.Array, target: jax.Array, t: ArrayLike) -> Plan:
    """Steps 3-4 for one scenario: a new plan from the isolated set (J,) bool, the estimated
    blocking positions (J,), the measured angles ``y`` (J,) and the target tip (2,) at time
    ``t``: ``replan_query``, the exact ``nearest_reachable``, ``replan_from``."""
    lock, current = replan_query(arm, isolated, theta0_hat, y)
    best = nearest_reachable(arm, lock, target, current)
    return replan_from(sup, plan, lock, best.theta, best.reachable, t)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Requests:
    """The re-plans one supervisor tick asks for, in ``S`` fixed slots (one device's batch of
    ``b`` scenarios; (D * S, ...) over D devices).

    Attributes:
      rows: (S,) int32 scenario of each slot, -1 for an empty one.
      mask, theta0: (S, J) the slots' ``Lock`` (bool; rad). Plain arrays, not a ``Lock``,
        which checks concrete values on the host whenever one is built (each program's output).
      target: (S, 2) target tips, m.
      current: (S, J) configurations to stay near, rad.
    """

    rows: jax.Array
    mask: jax.Array
    theta0: jax.Array
    target: jax.Array
    current: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Answers:
    """The exact solver's answers to ``Requests``: ``theta`` (S, J) rad, ``reachable`` (S,),
    ``distance`` (S,) m from the target."""

    theta: jax.Array
    reachable: jax.Array
    distance: jax.Array


def accommodation(sup: Supervisor, code, final, alarmed, plan_mask, replaced, released, gripper: bool) -> tuple[jax.Array, jax.Array]:
    """The supervisor's policy for one scenario at a tick (docs/supervisor.md has its state
    diagram): ``(lock (J,), replace (J,))``, the joints to hold at their estimated blocking
    angles (re-planning the others when it changes) and the encoders the loop replaces by
    their virtual encoders from now on.

    ``code`` () is the diagnosis so far (``jaxfdi.core.diagnosis.diagnose`` on the carry),
    ``final`` () whether it is decided by now; ``alarmed`` (J,) the joints whose ``x_c1``
    alarmed, ``plan_mask`` (J,) the lock the plan was made for, ``replaced`` (J,) the
    encoders already replaced, ``released`` (J,) the joints whose jam cleared (never locked
    again); ``gripper`` (static) ``X_g`` among the outputs.

    With ``X_g``: nothing is done before the decision (an actuator's joint is blocked anyway
    for the ``wait``; an encoder's reading would be wrong to lock); actuator ``i``: lock it;
    encoder ``i``: replace it, keep every joint; gripper sensor: nothing (``X_g`` is not in
    the loop); ``multiple``: lock the alarmed joints but those whose encoder is replaced;
    ``ambiguous``: ``Supervisor.ambiguous``. Without ``X_g`` every alarm is ambiguous at once:
    ``"lock"`` locks the alarmed joints (the paper's steps 1-4)."""
    n_joints = alarmed.shape[-1]
    stop = sup.ambiguous == "stop"
    everything = jnp.ones_like(alarmed)
    if not gripper:
        lock = (jnp.any(alarmed) & everything) if stop else alarmed
        return lock & ~released, jnp.zeros_like(alarmed)
    j = jnp.arange(n_joints)
    actuator = (code >= 1) & (code <= n_joints) & (j == code - 1)
    encoder = (code > n_joints) & (code <= 2 * n_joints) & (j == code - 1 - n_joints)
    multiple, ambiguous = code == 2 * n_joints + 2, code == 2 * n_joints + 3
    alarmed = alarmed & ~replaced
    decided = actuator | (multiple & alarmed) | (ambiguous & (everything if stop else alarmed))
    return jnp.where(final, decided, plan_mask) & ~released, final & encoder


def n_slots(sup: Supervisor, b: int) -> int:
    """Re-plan slots per tick for a local batch of ``b`` scenarios (``Supervisor.slots``).
    A batch of fewer than 16 gets 16 too (empty slots ask nothing): every small batch shares
    one compiled solver program."""
    return sup.slots if sup.slots > 0 else max(16, b // 64)


def requests(arm: Arm, sup: Supervisor, plan_mask: jax.Array, isolated: jax.Array, theta0_hat: jax.Array, y: jax.Array, targets: jax.Array) -> Requests:
    """A tick's ``Requests`` over a local batch of ``b`` scenarios: the first ``S`` of those
    whose isolated set (b, J) differs from the one their plan was made for (``plan_mask``), with their
    estimated blocking positions ``theta0_hat`` (b, J), measured angles ``y`` (b, J) rad and
    target tips (b, 2) m; scenarios beyond the slots wait for the next tick."""
    b = y.shape[0]
    needs = jnp.any(isolated != plan_mask, axis=-1)
    idx = jnp.nonzero(needs, size=n_slots(sup, b), fill_value=-1)[0].astype(jnp.int32)
    rows = jnp.maximum(idx, 0)  # an empty slot asks its question of the first scenario
    lock, current = jax.vmap(replan_query, in_axes=(None, 0, 0, 0))(arm, isolated[rows], theta0_hat[rows], y[rows])
    return Requests(rows=idx, mask=lock.mask, theta0=lock.theta0, target=targets[rows], current=current)


def answer(arm: Arm, req: Requests, table: ZoneTable | None = None) -> Answers:
    """The nearest solutions for ``Requests`` (S rows): exact, or from the stored ``table``
    where it holds the lock (the exact solver for the rest, run only when a slot needs it);
    nothing is computed when every slot is empty."""

    def exact(req):
        best = nearest_reachable(arm, Lock(req.mask, req.theta0), req.target, req.current)
        return Answers(best.theta, best.reachable, best.distance)

    def stored(req):
        best, covered = table_nearest(table, arm, Lock(req.mask, req.theta0), req.target)
        ans = Answers(best.theta, best.reachable, best.distance)
        pick = lambda: jax.tree_util.tree_map(lambda a, b: jnp.where(covered.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), ans, exact(req))  # noqa: E731
        return jax.lax.cond(jnp.any(~covered & (req.rows >= 0)), pick, lambda: ans)

    solve = exact if table is None else stored

    def idle(req):
        return Answers(req.current, jnp.ones(req.rows.shape, bool), jnp.zeros(req.rows.shape, req.current.dtype))

    return jax.lax.cond(jnp.any(req.rows >= 0), solve, idle, req)


def apply_answers(sup: Supervisor, plans: Plan, req: Requests, ans: Answers, t: ArrayLike) -> tuple[Plan, jax.Array]:
    """The new plans of the answered slots (``replan_from`` at time ``t`` s, that of the sample
    after the tick) put into the batch ``plans`` (b, ...); returns ``(plans, replanned (b,)
    bool)``. Empty slots change nothing."""
    b = plans.count.shape[0]
    old = jax.tree_util.tree_map(lambda x: x[jnp.maximum(req.rows, 0)], plans)
    new = jax.vmap(replan_from, in_axes=(None, 0, 0, 0, 0, None))(sup, old, Lock(req.mask, req.theta0), ans.theta, ans.reachable, t)
    rows = jnp.where(req.rows < 0, b, req.rows)  # out of range: an empty slot writes nothing
    put = lambda o, u: o.at[rows].set(u, mode="drop")  # noqa: E731
    done = jnp.zeros(b, bool).at[rows].set(True, mode="drop")
    return jax.tree_util.tree_map(put, plans, new), done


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
      encoder_replaced: (B, J) the supervisor replaced the joint's encoder in the loop by its
        virtual encoder (diagnosis ``E_i`` with ``X_g`` in the outputs).
      replace_time: (B,) time of the first replacement, s (nan if none).
      releases: (B,) int, joints whose lock the supervisor released (a jam that cleared).
      release_time: (B,) time of the first release, s (nan if none).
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
    encoder_replaced: jax.Array
    replace_time: jax.Array
    releases: jax.Array
    release_time: jax.Array


def outcome(
    plan: Plan,
    *,
    final_theta: jax.Array,
    final_tip: jax.Array,
    goal_tip: jax.Array,
    optimal_error: jax.Array,
    onset_time: jax.Array,
    motion: jax.Array,
    replaced: jax.Array,
    replace_time: jax.Array,
    releases: jax.Array,
    release_time: jax.Array,
    unreachable_tol: float = 1e-4,
) -> SupervisorOutcome:
    """One scenario's ``SupervisorOutcome`` from its final plan and pose (unbatched):
    ``final_theta`` (J,) rad, ``final_tip`` and ``goal_tip`` (2,) m, ``optimal_error`` () m,
    ``onset_time`` () s, ``motion`` (J,) rad of joint travel, the encoders ``replaced`` (J,)
    bool and ``replace_time`` () s (nan: none), the ``releases`` () int and ``release_time``
    () s (nan: none); ``unreachable_tol`` in m.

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
        encoder_replaced=replaced,
        replace_time=replace_time,
        releases=releases,
        release_time=release_time,
    )
