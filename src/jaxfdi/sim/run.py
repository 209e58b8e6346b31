"""``simulate``: checks the inputs, casts them, pads the batch and runs it sharded over the
devices (one compiled program per device set, horizon and switches); chunked runs and the
exact optimal error for plain runs.
"""

from __future__ import annotations

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi._validation import (
    as_float_array,
    check_choice,
    check_dtype,
    check_memory,
    check_nonnegative_int,
    check_positive,
    check_positive_int,
    check_range,
    check_seed,
    check_within_limits,
    numeric_array,
)
from jaxfdi.batching import Progress, map_chunks, n_rows, pad_batch
from jaxfdi.compilecache import SavedProgram
from jaxfdi.core.arm import Arm, forward_kinematics
from jaxfdi.core.diagnosis import uses_gripper
from jaxfdi.core.sensors import sensor_fault_active
from jaxfdi.dynamics import check_rigid
from jaxfdi.fusion import SIMULATOR, Layout, check_layout
from jaxfdi.kinematics.table import check_zone_table
from jaxfdi.plants import is_servo, plant_kind, state_order
from jaxfdi.sim.devices import SCENARIO_AXIS, scan_options, scenario_mesh, shard_scenarios, use_all_cores
from jaxfdi.sim.loop import Features, rollout
from jaxfdi.sim.params import SimParams, check_params, default_params
from jaxfdi.sim.records import Metrics, Scenario, Trajectory, check_faults
from jaxfdi.sim.segments import optimal_errors, optimal_rows, run_supervised
from jaxfdi.sim.supervisor import AMBIGUOUS, Supervisor, n_slots

_tips = jax.jit(forward_kinematics)  # the targets of the optimal-error pass, one small program


def with_optimal_error(metrics: Metrics, scenarios: Scenario, arm: Arm | None = None, unreachable_tol: float = 1e-4, devices=None, slots: int = 0) -> Metrics:
    """Fills ``optimal_tip_error`` (exact nearest distance to the target with the truly
    blocked joints, ``k = 1``, at their true blocking positions), ``excess_error``,
    ``truly_unreachable`` (optimal error above ``unreachable_tol`` m) and ``alarm_correct``.

    ``simulate`` does this itself when the supervisor is on; call it for plain runs.
    ``devices`` (default: the local ones) share the rows; ``slots`` per device and call
    (0: as many as a default ``Supervisor`` has on this batch, whose program it reuses).
    """
    use_all_cores()
    arm = Arm() if arm is None else arm
    devices = tuple(jax.local_devices() if devices is None else devices)
    dtype = np.dtype(jnp.asarray(metrics.final_theta).dtype)
    a = lambda x: np.asarray(x, dtype)  # noqa: E731
    fault, theta0_true, final_theta, goal = (a(x) for x in (scenarios.fault, metrics.theta0_true, metrics.final_theta, scenarios.theta_goal))
    blocked = (fault >= 1) & np.isfinite(theta0_true)
    arm = cast_floats(arm, dtype)
    theta0 = np.where(blocked, theta0_true, np.broadcast_to(a(arm.lower), blocked.shape))
    target = np.asarray(_tips(arm, goal))
    slots = slots or n_slots(Supervisor(), -(-len(fault) // len(devices)))
    opt = optimal_errors(arm, blocked, theta0, target, final_theta, devices, slots)
    truly = opt > unreachable_tol
    return dataclasses.replace(
        metrics,
        optimal_tip_error=jnp.asarray(opt),
        excess_error=jnp.asarray(metrics.final_tip_error) - opt,
        truly_unreachable=jnp.asarray(truly),
        alarm_correct=jnp.asarray(metrics.alarm_unreachable) == truly,
    )


@functools.cache
def compiled_runner(devices: tuple, n_steps: int, record: bool, features: Features = Features(), options: tuple = ()):
    """The jitted batch run without the supervisor (``jaxfdi.sim.segments`` runs it with one)
    for a device set; the scenario axis is split with ``shard_map``
    so each device steps its own scenarios with no communication inside the loop.
    ``features`` (``jaxfdi.sim.loop.Features``, its ``layout`` included) compile only what the
    batch uses; ``options`` are the XLA compiler options as ``(name, value)`` pairs
    (``jaxfdi.sim.devices.scan_options``). Every argument is part of the cache key."""
    mesh = scenario_mesh(list(devices))
    spec = jax.sharding.PartitionSpec(SCENARIO_AXIS)
    rep = jax.sharding.PartitionSpec()

    def local(arm, params, scenarios):
        return rollout(arm, params, scenarios, n_steps, record, features)

    # check_vma=False: the carry starts from replicated zeros and becomes per-device data
    body = jax.shard_map(local, mesh=mesh, in_specs=(rep, rep, spec), out_specs=spec, check_vma=False)
    return SavedProgram(body, f"run.compiled_runner{(n_steps, record, features)}", mesh, options=options)


MAX_STEPS = 2**31 - 1  # sample counters are int32


def validate_inputs(arm: Arm, params: SimParams, scenarios: Scenario, n_steps) -> tuple[int, tuple]:
    """Checks concrete inputs before tracing; returns ``(n_steps, batch_shape)``."""
    n_steps = check_positive_int("n_steps (horizon)", n_steps)
    if n_steps > MAX_STEPS:
        raise ValueError(f"n_steps (horizon) = {n_steps} is more than {MAX_STEPS} samples (the step counters are int32); simulate in shorter runs")
    check_params(params)
    n_joints = arm.n_joints
    start = as_float_array("scenario.theta_start", scenarios.theta_start)
    if start.ndim not in (1, 2) or start.shape[-1] != n_joints:
        raise ValueError(f"scenario.theta_start must have shape (J,) or (B, J) with J = {n_joints}, got {start.shape}")
    batch = start.shape[:-1]
    kind = plant_kind(scenarios.plant)
    expected = {
        "theta_goal": batch + (n_joints,),
        "move_start": batch,
        "move_duration": batch,
        "fault": batch + (n_joints,),
        "encoder_noise": batch,
        "gripper_noise": batch,
        "seed": batch,
    }
    if kind == "servo":
        order = np.shape(scenarios.plant.b)[-1]
        expected |= {"plant.a": batch + (n_joints, order, order), "plant.b": batch + (n_joints, order)}
    for name, shape in expected.items():
        value = getattr(scenarios.plant, name[6:]) if name.startswith("plant.") else getattr(scenarios, name)
        if np.shape(value) != shape:
            raise ValueError(f"scenario.{name} has shape {np.shape(value)}; expected {shape} to match theta_start {start.shape}")
    if kind == "rigid":
        try:
            check_rigid(scenarios.plant, batch)
        except ValueError as exc:
            raise ValueError(f"scenario.plant: {exc}") from exc
        if scenarios.plant.n_joints != n_joints:
            raise ValueError(f"scenario.plant (a RigidArm) has {scenarios.plant.n_joints} joints; the arm has {n_joints}")
    check_seed("scenario.seed", scenarios.seed)
    check_faults(scenarios, batch, n_joints)
    onset = numeric_array("scenario.onset", scenarios.onset).astype(np.float64)
    if onset.shape != batch:
        raise ValueError(f"scenario.onset has shape {onset.shape}; expected {batch} to match theta_start {start.shape}")
    if np.any(np.isnan(onset)) or np.any(onset < 0):
        raise ValueError("scenario.onset must be >= 0 s (inf for a fault that never starts), not NaN")
    check_within_limits("scenario.theta_start", start, arm.lower, arm.upper)
    check_within_limits("scenario.theta_goal", scenarios.theta_goal, arm.lower, arm.upper)
    check_range("scenario.fault", as_float_array("scenario.fault", scenarios.fault), 0.0, 1.0)
    check_range("scenario.move_start", as_float_array("scenario.move_start", scenarios.move_start), 0.0, None, unit="s")
    check_range("scenario.move_duration", as_float_array("scenario.move_duration", scenarios.move_duration), 0.0, None, lo_open=True, unit="s")
    check_range("scenario.encoder_noise", as_float_array("scenario.encoder_noise", scenarios.encoder_noise), 0.0, None, unit="rad")
    check_range("scenario.gripper_noise", as_float_array("scenario.gripper_noise", scenarios.gripper_noise), 0.0, None, unit="m")
    if kind == "servo":
        as_float_array("scenario.plant.a", scenarios.plant.a)
        as_float_array("scenario.plant.b", scenarios.plant.b)
    check_params_fit(params, scenarios.plant, n_joints)
    return n_steps, batch


def check_params_fit(params: SimParams, plant, n_joints: int) -> None:
    """``params`` fit the arm's ``n_joints`` and the plant (the FDI model's state order)."""
    for name in ("kp", "ki", "u_max"):
        if np.shape(getattr(params.controller, name)) != (n_joints,):
            raise ValueError(f"params.controller.{name} must have shape ({n_joints},)")
    for name in ("k_r", "k_i"):
        if np.shape(getattr(params.observer, name)) != (n_joints,):
            raise ValueError(f"params.observer.{name} must have shape ({n_joints},)")
    model = params.observer.model
    if state_order(model) != state_order(plant):
        raise ValueError(f"params.observer.model has {state_order(model)} states per joint but the plant has {state_order(plant)}: they must match")
    if (np.shape(model.b)[:-1] if plant_kind(model) == "servo" else (model.n_joints,)) != (n_joints,):
        raise ValueError(f"params.observer.model must describe {n_joints} joints like the arm")


def prepare_batch(arm: Arm, params: SimParams, scenarios: Scenario, n_steps, dtype=None) -> tuple[SimParams, Scenario, int, tuple]:
    """The one way into the simulator's programs for ``simulate``, the tuner, the calibration,
    the comparison and the sensitivity method: the concrete inputs checked before tracing
    (``validate_inputs``), an unbatched scenario given a batch axis of one, the noise seeds as
    uint32 and, unless ``dtype`` is None, every float of ``params`` and ``scenarios`` cast to it.

    Returns ``(params, scenarios (B, ...), n_steps, batch shape as given)``.
    """
    n_steps, batch = validate_inputs(arm, params, scenarios, n_steps)
    scen = scenarios if batch else jax.tree_util.tree_map(lambda x: np.asarray(x)[None], scenarios)
    scen = dataclasses.replace(scen, seed=np.asarray(scen.seed).astype(np.uint32))
    if dtype is not None:
        params, scen = cast_floats(params, dtype), cast_floats(scen, dtype)
    return params, scen, n_steps, batch


def cast_floats(tree, dtype):
    """Floating leaves to ``dtype``; integer and boolean leaves keep their kind."""

    def cast(x):
        x = jnp.asarray(x)
        return x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x

    return jax.tree_util.tree_map(cast, tree)


def memory_needed(batch: int, n_steps: int, n_joints: int, record: bool, itemsize: int) -> float:
    """Bytes a run of ``batch`` scenarios needs, roughly: the carry and inputs of every
    scenario (about 200 numbers), and with ``record`` the trajectories (7 per-joint signals,
    the alarm flags, tip and gripper, per sample), twice (the scan's output, then swapped)."""
    state = batch * 200 * 8
    signals = 2.0 * batch * n_steps * ((7 * n_joints + 4) * itemsize + n_joints) if record else 0.0
    return state + signals


def batch_features(params: SimParams, scenarios: Scenario, record: bool, layout: Layout = SIMULATOR) -> Features:
    """What a concrete batch uses (``jaxfdi.sim.loop.Features``): a batch without sensor noise
    runs a program that draws none, one without the extended fault model or sensor faults a
    program without them (the same numbers, faster); the program laid out by ``layout``."""
    a = lambda x: np.asarray(x)  # noqa: E731
    gripper_noise = np.any(a(scenarios.gripper_noise) != 0) and (record or uses_gripper(params.diagnosis))
    sf = scenarios.sensor
    fault = a(scenarios.fault)
    return Features(
        noise=bool(np.any(a(scenarios.encoder_noise) != 0) or gripper_noise),
        timing=bool(
            np.any(a(scenarios.stagger) != 0)
            or np.any(np.isfinite(a(scenarios.clear)))
            or np.any(a(scenarios.ramp) != 0)
            or np.any(a(scenarios.mix) & np.any((fault > 0) & (fault < 1), -1))
        ),
        sensors=bool(
            np.any(np.isfinite(a(sf.onset)) & sensor_fault_active(jax.tree_util.tree_map(a, sf)))
            or np.any(np.isfinite(a(sf.gripper_onset)) & np.any(a(sf.gripper_bias) != 0, -1))
        ),
        partial=bool(np.any((fault > 0) & (fault < 1)) and is_servo(params.observer.model, 2)),
        layout=layout,
    )


def run_batch(
    arm: Arm,
    params: SimParams,
    scenarios: Scenario,
    n_steps: int,
    record: bool,
    dtype,
    devices=None,
    supervisor: Supervisor | None = None,
    layout: Layout = SIMULATOR,
):
    """Runs a validated (B, ...) batch, sharded over ``devices`` (default: all local ones).

    The batch is padded to a multiple of the device count and the padding dropped again,
    so results do not depend on how many devices there are (events, times and angles bitwise;
    float32 running sums such as ``k_hat`` to the last bits, as XLA vectorises other row counts
    differently).
    """
    devices = jax.local_devices() if devices is None else devices
    features = batch_features(params, scenarios, record, layout)
    scen = dataclasses.replace(scenarios, seed=np.asarray(scenarios.seed).astype(np.uint32))
    scen, size = pad_batch(scen, len(devices))
    scen = shard_scenarios(cast_floats(scen, dtype), scenario_mesh(devices))
    devices = tuple(devices)
    options = tuple(sorted(scan_options(devices, features.layout).items()))
    arm, params = cast_floats(arm, dtype), cast_floats(params, dtype)
    if supervisor is None:
        metrics, signals = compiled_runner(devices, n_steps, record, features, options)(arm, params, scen)
    else:
        sup = cast_floats(supervisor, dtype)
        # the virtual encoders; the probe of locked joints (none while "stop" holds the arm still)
        probe = bool(np.any(np.asarray(supervisor.probe) > 0)) and supervisor.ambiguous != "stop"
        features = features._replace(accommodate=uses_gripper(params.diagnosis), probe=probe)
        metrics, signals = run_supervised(arm, params, scen, sup, n_steps, record, devices, features, options)
    trim = lambda x: x[:size]  # noqa: E731
    metrics, signals = jax.tree_util.tree_map(trim, metrics), (jax.tree_util.tree_map(trim, signals) if record else None)
    if supervisor is not None:  # the exact optimum, through the solver program of the ticks
        metrics = with_optimal_error(metrics, scenarios, arm, devices=devices, slots=optimal_rows(supervisor, len(scen.fault) // len(devices)))
    return metrics, signals


def simulate(
    scenarios: Scenario,
    *,
    arm: Arm | None = None,
    params: SimParams | None = None,
    n_steps: int = 3000,
    record: bool = False,
    dtype=jnp.float32,
    supervisor: Supervisor | bool | None = None,
    layout: Layout = SIMULATOR,
):
    """Simulates a batch of scenarios (jit-compiled, vmapped over the leading axis).

    Args:
      scenarios: a ``Scenario`` with fields of shape (B, ...) (or unbatched, (...)).
      arm: the arm (default ``Arm()``); used for limits, tip and gripper.
      params: shared parameters (default ``default_params()``).
      n_steps: horizon in samples (static: a new value compiles once).
      record: also return the ``Trajectory``.
      dtype: ``jnp.float32`` (default) or ``jnp.float64`` (needs ``jax_enable_x64``).
      supervisor: the fault-tolerant supervisor (steps 1-4): a ``Supervisor``, ``True`` for
        the default one, or ``None``/``False`` (default) for plain FDI without re-planning.
      layout: the program's ``jaxfdi.fusion.Layout`` (static): ``fusion.SIMULATOR`` (default),
        ``fusion.LEAN`` (the classic emitters: less compile time for a slower run, the
        numbers equal to rounding: for many small runs) or ``fusion.Layout(unroll=True)``
        (the coupled arm's RK4 stages written out: a longer compile).
    Returns:
      ``Metrics`` with leading axis B, or ``(Metrics, Trajectory)`` when ``record``.

    On CPU the first call, if JAX has not started yet, applies ``jaxfdi.configure_cpu()`` (one
    device per core; ``JAXFDI_CPU=keep`` opts out, see ``jaxfdi.sim.devices.use_all_cores``),
    and the batch is sharded over all local devices. A batch without encoder noise runs a
    program that draws none, with the same results.
    """
    use_all_cores()
    arm = Arm() if arm is None else arm
    params = default_params() if params is None else params
    _, scen, n_steps, batch = prepare_batch(arm, params, scenarios, n_steps)
    dtype = check_dtype(dtype)
    size = int(np.prod(batch, dtype=np.int64)) if batch else 1
    advice = "record fewer scenarios or steps (metrics without record= are streamed)" if record else "simulate the batch in chunks (run_chunked)"
    check_memory(f"simulate({size} scenarios x {n_steps} steps, record={record})", memory_needed(size, n_steps, arm.n_joints, record, dtype.itemsize), advice)
    if supervisor is True:
        supervisor = Supervisor()
    elif supervisor is False:
        supervisor = None
    if supervisor is not None:
        check_positive("supervisor.speed", np.asarray(supervisor.speed))
        check_positive("supervisor.min_duration", np.asarray(supervisor.min_duration))
        check_positive("supervisor.rigid_min_duration", np.asarray(supervisor.rigid_min_duration))
        check_range("supervisor.probe", as_float_array("supervisor.probe", supervisor.probe, ()), 0.0, None, unit="rad")
        check_positive("supervisor.probe_period", np.asarray(supervisor.probe_period))
        check_positive_int("supervisor.period", supervisor.period)
        check_nonnegative_int("supervisor.slots", supervisor.slots)
        if not isinstance(supervisor.inline, bool):
            raise ValueError(f"supervisor.inline must be True or False, got {supervisor.inline!r}")
        check_choice("supervisor.ambiguous", supervisor.ambiguous, AMBIGUOUS)
        if supervisor.table is not None:
            check_zone_table("supervisor.table", supervisor.table, arm)
            if supervisor.inline:
                raise ValueError("supervisor.table needs the solver program of its own: set supervisor.inline=False")
    metrics, signals = run_batch(arm, params, scen, n_steps, record, dtype, supervisor=supervisor, layout=check_layout(layout))
    if not batch:
        metrics = jax.tree_util.tree_map(lambda x: x[0], metrics)
    if not record:
        return metrics
    t = jnp.arange(n_steps, dtype=dtype) * jnp.asarray(params.dt, dtype)
    traj = Trajectory(t=t, **signals)
    if not batch:
        traj = dataclasses.replace(jax.tree_util.tree_map(lambda x: x[0], traj), t=t)
    return metrics, traj


def run_chunked(scen, n_chunks: int, *, progress: Progress | None = None, **simulate_kwargs):
    """``simulate`` in ``n_chunks`` equal chunks (the last one padded, so one compilation
    serves all). Returns ``(metrics as numpy, seconds of the first chunk, throughput of the
    others in scenario-steps/s or nan)``; ``progress(done, total, info)`` after each chunk."""
    total = n_rows(scen)
    size = -(-total // max(1, min(n_chunks, total)))
    steps = simulate_kwargs.get("n_steps", 3000)
    took = []

    def run(chunk):
        start = time.perf_counter()
        out = jax.block_until_ready(simulate(chunk, **simulate_kwargs))
        took.append(time.perf_counter() - start)
        return out

    def report(done, total_, info):
        if progress is not None:
            progress(done, total_, dict(scen_steps_per_s=f"{size * steps / took[-1]:.3g}"))

    metrics = map_chunks(run, scen, size, progress=report)
    later = sum(took[1:])
    return metrics, took[0], ((len(took) - 1) * size * steps / later if later > 0 else float("nan"))
