"""The supervised run: the scan in segments between the supervisor's ticks, with the exact
solver as a program of its own.

Inlined at the ticks of one scan, the exact ``nearest_reachable`` made the supervised program
about six times longer to compile than the plain one (docs/performance.md, "Time to a first
result"). Here the run is a sequence of programs, all dispatched without waiting for one
another (the carry stays on the devices):

- ``setup``: the constants, the target tips and the initial carry;
- ``segment``: the previous tick's answers applied at its first sample, then the plain scan
  tick after tick (``Supervisor.period`` samples each) up to the first tick that asks for
  re-plans, whose ``Requests`` (in fixed slots) it returns; each device stops at its own;
- ``tail``: the samples after the last tick, when the horizon is not a multiple of the period;
- ``solver``: the exact answers to a tick's requests (compiled with XLA's classic emitters,
  in a thread of its own while the segment compiles; ``optimal_errors`` reuses it);
- ``finish``: the last tick's answers applied, then the metrics.

With ``Supervisor.inline`` the segment answers and applies every tick itself: one segment runs
the horizon. Each program is compiled once per device set, horizon, switches and slot count,
and every device steps its own scenarios (``shard_map``), as in the plain run. The arguments
are packed one array per dtype (``jaxfdi.sim.lanes.pack``): the host pays per argument at
every call.
"""

from __future__ import annotations

import dataclasses
import functools
import threading
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec

from jaxfdi.compilecache import SavedProgram
from jaxfdi.core.arm import Arm
from jaxfdi.core.diagnosis import diagnose
from jaxfdi.plants import is_servo
from jaxfdi.sim.devices import SCENARIO_AXIS, scenario_mesh
from jaxfdi.sim.lanes import Packing, from_lanes, pack, packing, to_lanes, unpack
from jaxfdi.sim.loop import Features, SimState, batch_signals, finish, lane_consts, loop_reading, reading, rollout_setup, scan_samples
from jaxfdi.sim.params import SimParams
from jaxfdi.sim.records import Scenario
from jaxfdi.sim.supervisor import Answers, Requests, Supervisor, accommodation, answer, apply_answers, for_plant, n_slots, requests, setpoint

ROWS = PartitionSpec(SCENARIO_AXIS)
REP = PartitionSpec()


def _sharded(devices: tuple, fn, in_specs: tuple, out_specs, options: tuple = (), donate: tuple = (), *, key: str):
    mesh = scenario_mesh(list(devices))
    # check_vma=False: the carry starts from replicated zeros and becomes per-device data
    body = jax.shard_map(fn, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False)
    return SavedProgram(body, key, mesh, donate, options)


def tick_applied(sup: Supervisor, servo: bool, params: SimParams, state: SimState, req: Requests, ans: Answers, n) -> SimState:
    """The carry (lane layout) at sample ``n``, the one after a tick, with the tick's answers
    in: the new plans, their set points from sample ``n`` on, and no integral wind-up of a
    joint held at its stop (its integrator zeroed once; its set point stays at the estimated
    blocking angle, plus the probe); with the probe on, the readings' swing starts afresh."""

    def apply(state):
        plan, v, z = from_lanes((state.plan, state.v, state.z))
        t = jnp.asarray(n).astype(z.dtype) * params.dt
        plans, done = apply_answers(for_plant(sup, servo), plan, req, ans, t)
        v_next = jax.vmap(functools.partial(setpoint, probe=state.swing is not None), in_axes=(0, None))(plans, t)
        z = jnp.where(done[:, None] & plans.mask, 0.0, z)
        plan, v, z = to_lanes((plans, jnp.where(done[:, None], v_next, v), z))
        state = dataclasses.replace(state, plan=plan, v=v, z=z)
        if state.swing is None:
            return state
        y = reading(state)
        return dataclasses.replace(state, swing=tuple(jnp.where(done[None, :], y, x) for x in state.swing))

    return jax.lax.cond(jnp.any(req.rows >= 0), apply, lambda s: s, state)


def tick_requests(arm: Arm, params: SimParams, sup: Supervisor, state: SimState, targets, n, n_steps: int) -> tuple[SimState, Requests]:
    """A tick at sample ``n`` (samples before it done) on a carry in the lane layout, with the
    target tips (b, 2) m: the supervisor's policy (``accommodation``) on the diagnosis so far,
    the encoders it replaces put into the carry, and the re-plans it asks for (``requests``).
    Without ``X_g`` and with ``Supervisor.ambiguous = "lock"`` the lock is the set of alarmed
    joints (no diagnosis computed)."""
    plan_mask, alarm_step, theta0_hat, y = from_lanes((state.plan.mask, state.det.alarm_step, state.det.theta0_hat, loop_reading(state)))
    alarmed = alarm_step < n_steps
    gripper = state.gripper is not None
    no = jnp.zeros_like(alarmed)
    released = no
    if state.swing is not None:  # a locked joint that follows its probe is free again
        lo, hi, probe = from_lanes((state.swing[0], state.swing[1], state.plan.probe))
        released = from_lanes(state.released)
        freed = plan_mask & (probe > 0) & (hi - lo > probe)
        fresh = jnp.any(freed & ~released, -1) & (from_lanes(state.release_step) == n_steps)
        released = released | freed
        state = dataclasses.replace(state, released=to_lanes(released), release_step=jnp.where(fresh, n, state.release_step))
    if not gripper and sup.ambiguous == "lock":
        return state, requests(arm, sup, plan_mask, alarmed & ~released, theta0_hat, y, targets)
    code, final, replaced = jnp.zeros(alarmed.shape[:1], jnp.int32), no[:, 0], no
    if gripper:
        code, done = jax.vmap(diagnose, in_axes=(None, 0, 0, None))(params.diagnosis, alarm_step, from_lanes(state.gripper), n_steps)
        final = done < n
    if state.replaced is not None:
        replaced = from_lanes(state.replaced)
    lock, replace = jax.vmap(accommodation, in_axes=(None, 0, 0, 0, 0, 0, 0, None))(sup, code, final, alarmed, plan_mask, replaced, released, gripper)
    if state.replaced is not None:
        fresh = jnp.any(replace & ~replaced, -1) & (from_lanes(state.replace_step) == n_steps)
        state = dataclasses.replace(state, replaced=to_lanes(replaced | replace), replace_step=jnp.where(fresh, n, state.replace_step))
    # a stopped joint holds where the loop has it, an alarmed one at its estimated blocking angle
    return state, requests(arm, sup, plan_mask, lock, jnp.where(alarmed, theta0_hat, y), y, targets)


def empty_requests(s: int, n_joints: int, dtype) -> tuple[Requests, Answers]:
    """Requests and answers in ``s`` slots that ask nothing."""
    zeros = jnp.zeros((s, n_joints), dtype)
    req = Requests(rows=jnp.full(s, -1, jnp.int32), mask=jnp.zeros((s, n_joints), bool), theta0=zeros, target=jnp.zeros((s, 2), dtype), current=zeros)
    return req, Answers(zeros, jnp.ones(s, bool), jnp.zeros(s, dtype))


@functools.cache
def solver_program(devices: tuple):
    """The solver over ``Requests`` of D * S rows split over ``devices`` (jitted: one
    compiled program per row count, dtype and table shape; ``supervisor.answer``), giving
    ``Answers``."""
    return _sharded(devices, answer, (REP, ROWS, REP), ROWS, key="segments.solver")


def optimal_rows(sup: Supervisor, b: int) -> int:
    """Rows per device of the solver program for a local batch of ``b``: the tick's slots, or
    with ``sup.inline`` (no slot-sized program to share) blocks of up to 1024 for the
    optimal-error pass."""
    return min(1024, b) if sup.inline else n_slots(sup, b)


# Calls of the tick solver's program the optimal-error pass makes before it compiles a 1024-row
# one: a default supervisor's slots (``n_slots``, max(16, b // 64)) need up to 68 for any batch,
# so they always reuse the tick solver (docs/performance.md)
MAX_CALLS = 128


def optimal_errors(arm: Arm, mask, theta0, target, current, devices: Sequence[jax.Device], slots: int) -> np.ndarray:
    """Exact nearest distances (M,) m of ``target`` (M, 2) m for the locks ``mask, theta0``
    (M, J), ties broken near ``current`` (M, J) rad, through ``solver_program`` in blocks of
    ``slots`` rows per device (the supervised run's program, no new compile) or, where that
    would take more than ``MAX_CALLS`` calls (never for a default supervisor's slots), of 1024."""
    devices = tuple(devices)
    m, n_joints = np.shape(mask)
    per = slots if m <= MAX_CALLS * slots * len(devices) else 1024
    size = per * len(devices)
    mesh = scenario_mesh(list(devices))
    sharding = NamedSharding(mesh, ROWS)
    solve = solver_program(devices)
    arm = jax.device_put(arm, NamedSharding(mesh, REP))  # placed once (and as the saved program's arguments are: jaxfdi.compilecache)
    out = []
    for start in range(0, m, size):
        rows = min(size, m - start)
        block = [
            np.concatenate([x[start : start + rows], np.repeat(x[start + rows - 1 : start + rows], size - rows, 0)]) for x in (mask, theta0, target, current)
        ]
        req = Requests(np.zeros(size, np.int32), *block)  # every slot asked: the last row repeated as padding
        out.append(solve(arm, jax.device_put(req, sharding), None).distance[:rows])
    return np.concatenate([np.asarray(d) for d in out]) if out else np.zeros(0)


@functools.cache
def programs(
    devices: tuple,
    n_steps: int,
    record: bool,
    features: Features,
    options: tuple,
    period: int,
    inline: bool,
    servo: bool,
    local_b: int,
    const_layout: Packing,
    fixed_layout: Packing,
    carry_layout: Packing,
):
    """The jitted programs of a supervised run (module docstring) for a device set, horizon,
    switches, ``options`` (the scan's XLA options, ``(name, value)`` pairs), the supervisor's
    ``period`` and ``inline`` (the solver inside the segment: one segment runs the horizon), the
    local batch size ``local_b`` and the ``Packing`` of ``(arm, params, supervisor)`` (which
    holds the static settings), of the fixed inputs and of the carry (``layouts``).

    Every program takes the arm, the parameters and the supervisor packed into one array per
    dtype, and the batch's fixed inputs and its carry packed likewise (``jaxfdi.sim.lanes.pack``):
    called once per tick, a program's host-side cost grows with its number of arguments."""
    full = n_steps // period * period  # samples up to the last tick
    rest = n_steps - full

    def unpacked(const, packed, carry):
        """Arm, parameters, supervisor; the scenarios, the scan's constants and the target
        tips; the carry and the buffers, in the lane layout."""
        arm, params, sup = unpack(const, const_layout)
        lane_scen, batched, targets = unpack(packed, fixed_layout)
        return (arm, params, sup), (lane_scen, lane_consts(params, batched), from_lanes(targets)), unpack(carry, carry_layout)

    def setup(const, scen):
        arm, params, sup = unpack(const, const_layout)
        fixed, state, buf = lane_carry(arm, params, scen, n_steps, record, features)
        return pack(fixed, fixed_layout), pack((state, buf), carry_layout), empty_requests(n_slots(sup, local_b), arm.n_joints, state.z.dtype)

    def samples(arm, params, lane_scen, lane_consts, state, buf, n, length):
        state, signals = scan_samples(arm, params, lane_scen, lane_consts, state, n, length, n_steps, record, features)
        if record:
            buf = jax.tree_util.tree_map(lambda b, x: jax.lax.dynamic_update_slice_in_dim(b, x, n, 0), buf, signals)
        return state, buf

    def segment(const, packed, carry, n, req, ans):
        """From sample ``n`` (one per device) up to the next tick that asks for re-plans, or
        the last tick."""
        (arm, params, sup), (lane_scen, lane_consts, targets), (state, buf) = unpacked(const, packed, carry)
        state = tick_applied(sup, servo, params, state, req, ans, n[0])
        nothing, _ = empty_requests(n_slots(sup, local_b), arm.n_joints, state.z.dtype)

        def go_on(loop):  # each device on its own: no collective, the program waits for the slower
            n, req = loop[2], loop[3]
            return (n[0] < full) & ~jnp.any(req.rows >= 0)

        def tick(loop):
            state, buf, n, _ = loop
            state, buf = samples(arm, params, lane_scen, lane_consts, state, buf, n[0], period)
            state, req = tick_requests(arm, params, sup, state, targets, n[0] + period, n_steps)
            if not inline:
                return state, buf, n + period, req
            state = tick_applied(sup, servo, params, state, req, answer(arm, req), n[0] + period)
            return state, buf, n + period, nothing

        state, buf, n, req = jax.lax.while_loop(go_on, tick, (state, buf, n, nothing))
        return pack((state, buf), carry_layout), n, req

    def tail(const, packed, carry, n, req, ans):
        """The samples after the last tick."""
        (arm, params, sup), (lane_scen, lane_consts, _), (state, buf) = unpacked(const, packed, carry)
        state = tick_applied(sup, servo, params, state, req, ans, n[0])
        state, buf = samples(arm, params, lane_scen, lane_consts, state, buf, n[0], rest)
        return pack((state, buf), carry_layout), n + rest

    def end(const, packed, carry, n, req, ans):
        (arm, params, sup), (lane_scen, _, targets), (state, buf) = unpacked(const, packed, carry)
        state = tick_applied(sup, servo, params, state, req, ans, n[0])
        metrics = jax.vmap(finish, in_axes=(None, None, 0, 0, 0, None))(arm, params, from_lanes(lane_scen), from_lanes(state), targets, n_steps)
        return metrics, (batch_signals(buf) if record else None)

    lanes = lambda layout: tuple(PartitionSpec(None, SCENARIO_AXIS) for _ in layout.dtypes)  # noqa: E731
    fixed, carry = lanes(fixed_layout), lanes(carry_layout)
    ins = (REP, fixed, carry, ROWS, ROWS, ROWS)
    # the static settings that make the programs, for their saved exports (jaxfdi.compilecache)
    key = repr((n_steps, record, features, period, inline, servo, local_b, const_layout, fixed_layout, carry_layout))
    return dict(
        setup=_sharded(devices, setup, (REP, ROWS), (fixed, carry, ROWS), key=f"segments.setup{key}"),
        segment=_sharded(devices, segment, ins, (carry, ROWS, ROWS), options, donate=(2,), key=f"segments.segment{key}"),
        tail=_sharded(devices, tail, ins, (carry, ROWS), options, donate=(2,), key=f"segments.tail{key}") if rest else None,
        solver=solver_program(devices),
        finish=_sharded(devices, end, ins, ROWS, key=f"segments.finish{key}"),
        full=full,
    )


def lane_carry(arm: Arm, params: SimParams, scen: Scenario, n_steps: int, record: bool, features: Features):
    """What the segments read and carry for a local batch, in the lane layout: ``(fixed,
    state, buffers)``, ``fixed = (scenarios, their batched constants, target tips)``, the
    initial carry and, with ``record``, zeroed buffers (N, ..., b) for the recorded signals."""
    consts, targets, state = rollout_setup(arm, params, scen, n_steps, features)
    lane_scen, batched = to_lanes((scen, consts))
    buf = None
    if record:
        one = jax.eval_shape(lambda: scan_samples(arm, params, lane_scen, lane_consts(params, batched), to_lanes(state), 0, 1, n_steps, True, features)[1])
        buf = jax.tree_util.tree_map(lambda x: jnp.zeros((n_steps,) + x.shape[1:], x.dtype), one)
    return (lane_scen, batched, to_lanes(targets)), to_lanes(state), buf


def layouts(arm: Arm, params: SimParams, scen: Scenario, n_steps: int, record: bool, features: Features) -> tuple[Packing, Packing]:
    """The ``Packing`` of ``lane_carry``'s fixed inputs and of its carry and buffers for a
    batch (traced abstractly, not run): hashable, part of the programs' cache key."""
    fixed, state, buf = jax.eval_shape(lambda a, p, s: lane_carry(a, p, s, n_steps, record, features), arm, params, scen)
    return packing(fixed), packing((state, buf))


def run_supervised(
    arm: Arm, params: SimParams, scen: Scenario, sup: Supervisor, n_steps: int, record: bool, devices: Sequence[jax.Device], features: Features, options: tuple
):
    """Runs a padded batch ``scen`` (B, ...) already placed on ``devices`` with the
    supervisor ``sup``; returns ``(Metrics (B, ...), signals as (B, N, ...) arrays or None)``.
    The solver compiles in a thread while the segment compiles."""
    devices = tuple(devices)
    mesh = scenario_mesh(list(devices))
    local_b = int(np.shape(scen.theta_start)[0]) // len(devices)
    table, sup = sup.table, dataclasses.replace(sup, table=None)  # the table goes to the solver alone
    const_layout = packing((arm, params, sup), lanes=False)
    p = programs(
        devices,
        n_steps,
        record,
        features,
        options,
        sup.period,
        sup.inline,
        is_servo(scen.plant),
        local_b,
        const_layout,
        *layouts(arm, params, scen, n_steps, record, features),
    )
    # placed once: an argument on another sharding would be copied at every call (2 ms each)
    arm, table, const = jax.device_put((arm, table, pack((arm, params, sup), const_layout)), NamedSharding(mesh, REP))
    fixed, carry, (req, ans) = p["setup"](const, scen)
    nothing = (req, ans)  # a tick that asks nothing (not donated: reused at the end)
    rows = optimal_rows(sup, local_b)
    ask = (
        req
        if rows == len(req.rows) // len(devices)
        else jax.device_put(empty_requests(rows * len(devices), arm.n_joints, req.current.dtype)[0], NamedSharding(mesh, ROWS))
    )
    warm = threading.Thread(target=lambda: jax.block_until_ready(p["solver"](arm, ask, table)), daemon=True)
    warm.start()  # XLA compiles single-threaded: the solver on the other core meanwhile
    n = jax.device_put(np.zeros(len(devices), np.int32), NamedSharding(mesh, ROWS))  # each device's next sample
    try:
        if p["full"]:
            seen = []
            # a segment runs up to the next tick that asks for re-plans; the host learns where
            # the run is from the segment before the last one dispatched, so the devices always
            # have the next one queued (at the end one or two segments that do nothing)
            while not (len(seen) > 1 and int(np.min(seen[-2])) >= p["full"]):
                carry, n, req = p["segment"](const, fixed, carry, n, req, ans)
                if warm is not None:
                    warm.join()
                    warm = None
                ans = nothing[1] if sup.inline else p["solver"](arm, req, table)  # inline: answered inside
                seen.append(n)
        if p["tail"] is not None:
            carry, n = p["tail"](const, fixed, carry, n, req, ans)
            req, ans = nothing  # the tail has no tick: its start applied the last answers
    finally:
        if warm is not None:
            warm.join()
    return p["finish"](const, fixed, carry, n, req, ans)
