"""One scenario's pure step and rollout (``lax.scan``), batched with ``vmap`` at the edge.

Order of one sample ``n``: measure ``y_n``; set point ``v_n``;
controller ``u_n``; observer ``x_c1,n``; plant and model step to ``n + 1``; detection logic
on ``x_c1,n``. Metrics are streamed in the carry, so a metrics-only run uses memory
independent of the number of steps; ``record=True`` also returns the trajectories.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from ._validation import as_float_array, check_positive, check_positive_int, check_range, check_within_limits
from .arm import Arm, forward_kinematics
from .control import PIGains, pi_control
from .detection import DetectorSettings, DetectorState, Metrics, detector_init, detector_update, summarize
from .observer import ObserverGains, observer_output, observer_update
from .faults import Lock
from .parallel import SCENARIO_AXIS, pad_batch, scenario_mesh, shard_scenarios
from .workspace import nearest_reachable
from .plant import DEFAULT_DT, DEFAULT_GAIN, DEFAULT_TAU, JointModel, plant_step, servo_zoh, split
from .sensors import GRIPPER_CHANNELS, normals, stream_key
from .supervisor import Plan, Supervisor, initial_plan, setpoint, supervise


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SimParams:
    """Everything shared by the scenarios of a batch: sample time, controller, observer, detector.

    Attributes:
      dt: () sample time ``Ts`` in s (the plant and model matrices are discretised with it).
      controller: the real PI controller of eq. 2.
      observer: the FDI structure of fig. 2 (gains ``K_R``, ``K_I`` and the nominal model).
      detector: alarm thresholds.
    """

    dt: jax.Array
    controller: PIGains
    observer: ObserverGains
    detector: DetectorSettings


def default_params(
    dt: float = DEFAULT_DT,
    *,
    tau=DEFAULT_TAU,
    gain=DEFAULT_GAIN,
    kp=(30.0, 30.0, 30.0),
    ki=(150.0, 150.0, 150.0),
    u_max=(12.0, 12.0, 12.0),
    k_r=(237.4, 199.4, 161.0),
    k_i=(1366.4, 1159.8, 945.3),
    threshold=(0.1299, 0.1065, 0.0863),
    hold: int = 5,
    smoothing: float = 0.0,
    effort_gain=(0.15, 0.15, 0.15),
    effort_pole: float = 0.98,
    drive_level: float = 1.0,
) -> SimParams:
    """The default parameters; every argument can be overridden.

    The nominal DC servos (``tau``, ``gain``), the PI controller of eq. 2, and an FDI
    structure that obeys the paper's rules (section 2): its loop is asymptotically stable and
    faster than the plant's PI loop on every joint (spectral radius 0.99414 / 0.99407 /
    0.99401 against 0.99421 / 0.99430 / 0.99443). ``K_R``, ``K_I`` are gradient-tuned
    (``jaxfdi.tuning``); the adaptive-threshold gain ``a = 0.15`` covers the 5 % plant
    mismatch (``x_c1 ~ (dK/K - dtau/tau) u``, at most 0.1 ``|u|``) with a margin for the
    observer's transients; ``h`` is calibrated for 2.5e-4 false alarms per noisy fault-free
    run, re-plan speeds included (``experiments/default_params.py`` reproduces it)."""
    dt = check_positive("dt (sample time)", dt)
    n = len(np.atleast_1d(tau))

    def vec(name, value, lo=None, lo_open=False):
        arr = as_float_array(name, np.broadcast_to(value, (n,)) if np.ndim(value) == 0 else value, (n,))
        check_range(name, arr, lo, None, lo_open=lo_open)
        return arr

    hold = check_positive_int("hold (consecutive samples)", hold)
    effort_gain = vec("effort_gain", effort_gain, 0.0)
    check_range("effort_gain", effort_gain, 0.0, 1.0, hi_open=True)
    effort_pole = float(as_float_array("effort_pole", effort_pole, ()))
    check_range("effort_pole", effort_pole, 0.0, 1.0, hi_open=True)
    smoothing = float(as_float_array("smoothing", smoothing, ()))
    check_range("smoothing", smoothing, 0.0, 1.0, hi_open=True)
    return SimParams(
        dt=np.float64(dt),
        controller=PIGains(kp=vec("kp", kp, 0.0, True), ki=vec("ki", ki, 0.0), u_max=vec("u_max", u_max, 0.0, True)),
        observer=ObserverGains(k_r=vec("k_r", k_r, 0.0, True), k_i=vec("k_i", k_i, 0.0), model=servo_zoh(vec("tau", tau), vec("gain", gain), dt)),
        detector=DetectorSettings(
            threshold=vec("threshold", threshold, 0.0, True),
            hold=np.int32(hold),
            smoothing=np.float64(smoothing),
            effort_gain=effort_gain,
            effort_pole=np.float64(effort_pole),
            drive_level=np.float64(check_positive("drive_level", drive_level)),
        ),
    )


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Scenario:
    """One arm + observer pair (or a batch: every field with a leading axis ``B``).

    Attributes:
      theta_start: (J,) start configuration in rad (plant and model start at rest there).
      theta_goal: (J,) goal configuration in rad.
      move_start: () start of the minimum-jerk move in s.
      move_duration: () its duration in s (> 0).
      fault: (J,) diagonal ``k`` of the fault matrix ``K_D``, each in [0, 1].
      onset: () fault onset ``t_f`` in s (``inf``: never).
      plant: the real joints (discretised at ``SimParams.dt``); differs from the model by
        the plant mismatch.
      encoder_noise: () standard deviation of the joint encoders in rad (0: off).
      gripper_noise: () standard deviation of the gripper position sensor in m (0: off).
      seed: () uint32 seed of the sensor noise.
    """

    theta_start: jax.Array
    theta_goal: jax.Array
    move_start: jax.Array
    move_duration: jax.Array
    fault: jax.Array
    onset: jax.Array
    plant: JointModel
    encoder_noise: jax.Array
    gripper_noise: jax.Array
    seed: jax.Array

    @property
    def batch_shape(self) -> tuple:
        return tuple(np.shape(self.theta_start)[:-1])


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Trajectory:
    """Recorded signals, (B, N, ...) for a batch of ``B`` scenarios over ``N`` samples.

    Attributes:
      t: (N,) sample times in s.
      setpoint: (B, N, J) set points ``v`` in rad.
      theta: (B, N, J) true joint angles in rad.
      measured: (B, N, J) encoder readings ``y`` in rad.
      theta_model: (B, N, J) model angles ``y_m`` in rad.
      u: (B, N, J) controller commands in V.
      x_c1: (B, N, J) corrective control in V.
      stat: (B, N, J) detection statistic ``s`` in V.
      alarm: (B, N, J) joint in alarm.
      tip: (B, N, 2) true tip position in m.
      gripper: (B, N, 2) measured gripper position in m.
    """

    t: jax.Array
    setpoint: jax.Array
    theta: jax.Array
    measured: jax.Array
    theta_model: jax.Array
    u: jax.Array
    x_c1: jax.Array
    stat: jax.Array
    alarm: jax.Array
    tip: jax.Array
    gripper: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SimState:
    """Carry of one scenario's scan."""

    x: tuple  # n plant state components, each (J,); x[0] is the joint angle
    z: jax.Array  # (J,) controller integral
    xm: tuple  # n model state components, each (J,)
    q: jax.Array  # (J,) observer residual integral
    det: DetectorState
    onset_step: jax.Array  # () first sample with t_n >= t_f, n_steps if none yet
    theta_block: jax.Array  # (J,) true angle at onset
    # noise-free twin of the observer (same commands, true angles): its statistic on a
    # faulty joint after onset is the fault's signature, which defines excitation
    xm_clean: tuple
    q_clean: jax.Array  # (J,)
    signature: jax.Array  # (J,) peak of the twin's statistic on faulty joints after onset
    noise_peak: jax.Array  # (J,) peak of |x_c1 - twin x_c1| (the noise part) there
    khat_num: jax.Array  # (J,)
    khat_den: jax.Array  # (J,)
    peak_healthy: jax.Array  # (J,)
    # y_n and v_n ride in the carry, computed at the end of the previous sample: XLA would
    # otherwise recompute them inside every fusion that reads them (measured: 25 % slower).
    y: jax.Array  # (J,) encoder reading of this sample
    v: jax.Array  # (J,) set point of this sample
    plan: Plan  # the move being followed (changed by the supervisor)
    motion: jax.Array  # (J,) joint travel so far, rad


def sample_inputs(params: SimParams, scenario: Scenario, key, theta, n, plan: Plan):
    """Encoder reading ``y_n`` and set point ``v_n`` of sample ``n`` for true angles ``theta (J,)``
    and the move ``plan`` being followed."""
    dtype = theta.dtype
    y = theta + scenario.encoder_noise * normals(key, n, 0, theta.shape[0], dtype)
    t = jnp.asarray(n).astype(dtype) * params.dt
    v = setpoint(plan, t)
    return y, v


def init_state(params: SimParams, scenario: Scenario, key, n_steps: int) -> SimState:
    """Plant and model at rest at the start configuration (unbatched scenario)."""
    theta = scenario.theta_start
    n_joints = theta.shape[-1]
    zeros = jnp.zeros(n_joints, theta.dtype)
    x = (theta,) + (zeros,) * (scenario.plant.order - 1)
    plan = initial_plan(scenario)
    y, v = sample_inputs(params, scenario, key, theta, 0, plan)
    return SimState(
        x=x,
        z=zeros,
        xm=x,
        q=zeros,
        det=detector_init(n_joints, n_steps, theta.dtype),
        onset_step=jnp.asarray(n_steps, jnp.int32),
        theta_block=jnp.full(n_joints, jnp.nan, theta.dtype),
        xm_clean=x,
        q_clean=zeros,
        signature=jnp.full(n_joints, -jnp.inf, theta.dtype),
        noise_peak=zeros,
        khat_num=zeros,
        khat_den=zeros,
        peak_healthy=zeros,
        y=y,
        v=v,
        plan=plan,
        motion=zeros,
    )


def step(params: SimParams, scenario: Scenario, consts, state: SimState, n, n_steps: int):
    """One sample of one scenario: returns ``(next_state, signals)`` (signals as a dict).

    ``consts = (noise key, split plant coefficients, split model coefficients)``, computed
    once per rollout outside the scan.
    """
    key, plant_coeffs, model_coeffs = consts
    dt = params.dt
    theta = state.x[0]
    t = n.astype(theta.dtype) * dt
    y, v = state.y, state.v
    u, z = pi_control(params.controller, v - y, state.z, dt)
    x_c1 = observer_output(params.observer, y, state.xm, state.q)

    active = t >= scenario.onset
    k_active = jnp.where(active, scenario.fault, 0.0)
    x = plant_step(plant_coeffs, state.x, u, k_active)
    xm, q = observer_update(model_coeffs, y, state.xm, state.q, u, x_c1, dt)
    det = detector_update(params.detector, state.det, x_c1, u, y, n, n_steps)

    first = active & (state.onset_step == n_steps)
    theta_block = jnp.where(first, theta, state.theta_block)
    # the fault's signature as the FDI structure sees it: the statistic of a noise-free twin
    # of the observer on a faulty joint after onset
    x_c1_clean = observer_output(params.observer, theta, state.xm_clean, state.q_clean)
    xm_clean, q_clean = observer_update(model_coeffs, theta, state.xm_clean, state.q_clean, u, x_c1_clean, dt)
    clean_stat = jnp.abs(x_c1_clean) - params.detector.effort_gain * det.effort
    signature = jnp.maximum(state.signature, jnp.where(k_active > 0, clean_stat, -jnp.inf))
    noise_peak = jnp.maximum(state.noise_peak, jnp.where(k_active > 0, jnp.abs(x_c1 - x_c1_clean), 0.0))
    driven = active & (jnp.abs(u) >= params.detector.drive_level)
    healthy = (~active) | (scenario.fault == 0)
    y_next, v_next = sample_inputs(params, scenario, key, x[0], n + 1, state.plan)
    next_state = SimState(
        x=x,
        z=z,
        xm=xm,
        q=q,
        det=det,
        onset_step=jnp.where(first, n, state.onset_step),
        theta_block=theta_block,
        xm_clean=xm_clean,
        q_clean=q_clean,
        signature=signature,
        noise_peak=noise_peak,
        khat_num=state.khat_num + jnp.where(driven, -x_c1 * u, 0.0),
        khat_den=state.khat_den + jnp.where(driven, u * u, 0.0),
        peak_healthy=jnp.maximum(state.peak_healthy, jnp.where(healthy, det.stat, 0.0)),
        y=y_next,
        v=v_next,
        plan=state.plan,
        motion=state.motion + jnp.abs(x[0] - theta),
    )
    signals = dict(setpoint=v, theta=theta, measured=y, theta_model=state.xm[0], u=u, x_c1=x_c1, stat=det.stat, alarm=det.alarm_step <= n)
    return next_state, signals


def rollout(arm: Arm, params: SimParams, scenarios: Scenario, n_steps: int, record: bool, supervisor: Supervisor | None = None):
    """Runs a local batch of ``b`` scenarios (leading axis) for ``n_steps`` samples.

    The time loop is outside the ``vmap`` of the per-scenario ``step``, so the supervisor
    can act at batch level on its own ticks. Returns ``Metrics`` (b, ...) and, if ``record``,
    the per-sample signals of ``Trajectory`` as (b, N, ...) arrays.
    """
    consts = jax.vmap(lambda sc: (stream_key(sc.seed), split(sc.plant), split(params.observer.model)))(scenarios)
    keys = consts[0]
    targets = jax.vmap(forward_kinematics, in_axes=(None, 0))(arm, scenarios.theta_goal)
    batched_step = jax.vmap(step, in_axes=(None, 0, 0, 0, None, None))
    state0 = jax.vmap(init_state, in_axes=(None, 0, 0, None))(params, scenarios, keys, n_steps)

    def tick(state, n):
        """Supervisor after sample n: re-plan, restart the move at sample n + 1."""
        t_next = (n + 1).astype(state.y.dtype) * params.dt
        isolated = state.det.alarm_step < n_steps
        plans, done = supervise(arm, supervisor, state.plan, isolated, state.det.theta0_hat, state.y, targets, t_next)
        v_next = jax.vmap(setpoint, in_axes=(0, None))(plans, t_next)
        # a blocked joint's controller is switched off: no integral wind-up against the stop
        z = jnp.where(done[:, None] & plans.mask, 0.0, state.z)
        return dataclasses.replace(state, plan=plans, v=jnp.where(done[:, None], v_next, state.v), z=z)

    def body(carry, _):
        state, n = carry  # the sample counter rides in the carry: no (n_steps,) input array
        state, signals = batched_step(params, scenarios, consts, state, n, n_steps)
        if supervisor is not None:
            state = jax.lax.cond(n % supervisor.period == supervisor.period - 1, tick, lambda s, _: s, state, n)
        if not record:
            return (state, n + 1), None
        signals["tip"] = jax.vmap(forward_kinematics, in_axes=(None, 0))(arm, signals["theta"])
        grip_noise = jax.vmap(normals, in_axes=(0, None, None, None, None))(keys, n, GRIPPER_CHANNELS, 2, signals["theta"].dtype)
        signals["gripper"] = signals["tip"] + scenarios.gripper_noise[:, None] * grip_noise
        return (state, n + 1), signals

    (final, _), signals = jax.lax.scan(body, (state0, jnp.asarray(0, jnp.int32)), None, length=n_steps)
    metrics = jax.vmap(finish, in_axes=(None, None, 0, 0, 0, None))(arm, params, scenarios, final, targets, n_steps)
    if record:
        signals = jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 0, 1), signals)
    return metrics, signals


def finish(arm: Arm, params: SimParams, scenario: Scenario, final: SimState, target, n_steps: int) -> Metrics:
    """Metrics of one scenario from its final carry (the optimal error is filled in later by
    ``with_optimal_error``: it needs the exact kinematics, which take long to compile)."""
    final_theta = final.x[0]
    return summarize(
        settings=params.detector,
        fault=scenario.fault,
        onset_step=final.onset_step,
        det=final.det,
        signature=final.signature,
        noise_peak=final.noise_peak,
        theta_block=final.theta_block,
        khat_num=final.khat_num,
        khat_den=final.khat_den,
        peak_healthy=final.peak_healthy,
        dt=params.dt,
        n_steps=n_steps,
        final_theta=final_theta,
        final_tip=forward_kinematics(arm, final_theta),
        goal_tip=target,
        optimal_error=jnp.asarray(jnp.nan, final_theta.dtype),
        plan=final.plan,
        motion=final.motion,
    )


@jax.jit
def _optimal_error(arm, fault, theta0_true, final_theta, theta_goal):
    blocked = (fault >= 1) & jnp.isfinite(theta0_true)
    lock = Lock(blocked, jnp.where(blocked, theta0_true, jnp.asarray(arm.lower, final_theta.dtype)))
    target = forward_kinematics(arm, theta_goal)
    return nearest_reachable(arm, lock, target, final_theta).distance


def with_optimal_error(metrics: Metrics, scenarios: Scenario, arm: Arm | None = None, unreachable_tol: float = 1e-4) -> Metrics:
    """Fills ``optimal_tip_error`` (exact nearest distance to the target with the truly
    blocked joints, ``k = 1``, at their true blocking positions), ``excess_error``,
    ``truly_unreachable`` (optimal error above ``unreachable_tol`` m) and ``alarm_correct``.

    ``simulate`` does this itself when the supervisor is on; call it for plain runs.
    """
    arm = Arm() if arm is None else arm
    dtype = jnp.asarray(metrics.final_theta).dtype
    opt = _optimal_error(cast_floats(arm, dtype), *(cast_floats(x, dtype) for x in (scenarios.fault, metrics.theta0_true, metrics.final_theta, scenarios.theta_goal)))
    truly = opt > unreachable_tol
    return dataclasses.replace(
        metrics,
        optimal_tip_error=opt,
        excess_error=metrics.final_tip_error - opt,
        truly_unreachable=truly,
        alarm_correct=metrics.alarm_unreachable == truly,
    )


@functools.lru_cache(maxsize=None)
def compiled_runner(devices: tuple, n_steps: int, record: bool, supervised: bool):
    """The jitted batch run for a device set; the scenario axis is split with ``shard_map``
    so each device steps its own scenarios with no communication inside the loop."""
    mesh = scenario_mesh(list(devices))
    spec = jax.sharding.PartitionSpec(SCENARIO_AXIS)
    rep = jax.sharding.PartitionSpec()

    def local(arm, params, scenarios, supervisor):
        return rollout(arm, params, scenarios, n_steps, record, supervisor if supervised else None)

    # check_vma=False: the carry starts from replicated zeros and becomes per-device data
    return jax.jit(jax.shard_map(local, mesh=mesh, in_specs=(rep, rep, spec, rep), out_specs=spec, check_vma=False))


def _simulate_batch(arm, params, scenarios, n_steps: int, record: bool, supervisor: Supervisor | None = None, devices=None):
    """Runs a (B, ...) batch whose size is a multiple of the number of ``devices``."""
    devices = tuple(jax.local_devices() if devices is None else devices)
    fn = compiled_runner(devices, n_steps, record, supervisor is not None)
    return fn(arm, params, scenarios, Supervisor() if supervisor is None else supervisor)


def validate_inputs(arm: Arm, params: SimParams, scenarios: Scenario, n_steps) -> tuple[int, tuple]:
    """Checks concrete inputs before tracing; returns ``(n_steps, batch_shape)``."""
    n_steps = check_positive_int("n_steps (horizon)", n_steps)
    check_positive("params.dt (sample time)", np.asarray(params.dt))
    n_joints = arm.n_joints
    start = as_float_array("scenario.theta_start", scenarios.theta_start)
    if start.ndim not in (1, 2) or start.shape[-1] != n_joints:
        raise ValueError(f"scenario.theta_start must have shape (J,) or (B, J) with J = {n_joints}, got {start.shape}")
    batch = start.shape[:-1]
    order = np.shape(scenarios.plant.b)[-1]
    expected = {
        "theta_goal": batch + (n_joints,),
        "move_start": batch,
        "move_duration": batch,
        "fault": batch + (n_joints,),
        "encoder_noise": batch,
        "gripper_noise": batch,
        "seed": batch,
        "plant.a": batch + (n_joints, order, order),
        "plant.b": batch + (n_joints, order),
    }
    for name, shape in expected.items():
        value = scenarios.plant.a if name == "plant.a" else scenarios.plant.b if name == "plant.b" else getattr(scenarios, name)
        if np.shape(value) != shape:
            raise ValueError(f"scenario.{name} has shape {np.shape(value)}; expected {shape} to match theta_start {start.shape}")
    onset = np.asarray(scenarios.onset, np.float64)
    if onset.shape != batch:
        raise ValueError(f"scenario.onset has shape {onset.shape}; expected {batch} to match theta_start {start.shape}")
    if np.any(np.isnan(onset)) or np.any(onset < 0):
        raise ValueError("scenario.onset must be >= 0 s (inf for a fault that never starts), not NaN")
    check_within_limits("scenario.theta_start", start, arm.lower, arm.upper)
    check_within_limits("scenario.theta_goal", scenarios.theta_goal, arm.lower, arm.upper)
    check_range("scenario.fault", as_float_array("scenario.fault", scenarios.fault), 0.0, 1.0)
    check_range("scenario.move_start", as_float_array("scenario.move_start", scenarios.move_start), 0.0, None)
    check_range("scenario.move_duration", as_float_array("scenario.move_duration", scenarios.move_duration), 0.0, None, lo_open=True)
    check_range("scenario.encoder_noise", as_float_array("scenario.encoder_noise", scenarios.encoder_noise), 0.0, None)
    check_range("scenario.gripper_noise", as_float_array("scenario.gripper_noise", scenarios.gripper_noise), 0.0, None)
    as_float_array("scenario.plant.a", scenarios.plant.a)
    as_float_array("scenario.plant.b", scenarios.plant.b)
    for name in ("kp", "ki", "u_max"):
        if np.shape(getattr(params.controller, name)) != (n_joints,):
            raise ValueError(f"params.controller.{name} must have shape ({n_joints},)")
    for name in ("k_r", "k_i"):
        if np.shape(getattr(params.observer, name)) != (n_joints,):
            raise ValueError(f"params.observer.{name} must have shape ({n_joints},)")
    if np.shape(params.observer.model.b) != (n_joints, order):
        raise ValueError(f"params.observer.model must have order {order} like the plant, shape ({n_joints}, {order})")
    return n_steps, batch


def cast_floats(tree, dtype):
    """Floating leaves to ``dtype``; integer and boolean leaves keep their kind."""

    def cast(x):
        x = jnp.asarray(x)
        return x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x

    return jax.tree_util.tree_map(cast, tree)


def run_batch(arm: Arm, params: SimParams, scenarios: Scenario, n_steps: int, record: bool, dtype, devices=None, supervisor: Supervisor | None = None):
    """Runs a validated (B, ...) batch, sharded over ``devices`` (default: all local ones).

    The batch is padded to a multiple of the device count and the padding dropped again,
    so results do not depend on how many devices there are (events, times and angles bitwise;
    float32 running sums such as ``k_hat`` to the last bits, as XLA vectorises other row counts
    differently).
    """
    devices = jax.local_devices() if devices is None else devices
    scen = dataclasses.replace(scenarios, seed=np.asarray(scenarios.seed).astype(np.uint32))
    scen, size = pad_batch(scen, len(devices))
    scen = shard_scenarios(cast_floats(scen, dtype), scenario_mesh(devices))
    sup = None if supervisor is None else cast_floats(supervisor, dtype)
    metrics, signals = _simulate_batch(cast_floats(arm, dtype), cast_floats(params, dtype), scen, n_steps, record, sup, tuple(devices))
    trim = lambda x: x[:size]  # noqa: E731
    return jax.tree_util.tree_map(trim, metrics), (jax.tree_util.tree_map(trim, signals) if record else None)


def simulate(
    scenarios: Scenario,
    *,
    arm: Arm | None = None,
    params: SimParams | None = None,
    n_steps: int = 3000,
    record: bool = False,
    dtype=jnp.float32,
    supervisor: Supervisor | bool | None = None,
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
    Returns:
      ``Metrics`` with leading axis B, or ``(Metrics, Trajectory)`` when ``record``.
    """
    arm = Arm() if arm is None else arm
    params = default_params() if params is None else params
    n_steps, batch = validate_inputs(arm, params, scenarios, n_steps)
    dtype = jnp.dtype(dtype)
    if dtype == jnp.float64 and not jax.config.jax_enable_x64:
        raise ValueError("dtype float64 needs jax.config.update('jax_enable_x64', True) before any JAX work")
    if dtype not in (jnp.float32, jnp.float64):
        raise ValueError(f"dtype must be float32 or float64, got {dtype}")
    scen = scenarios
    if not batch:
        scen = jax.tree_util.tree_map(lambda x: np.asarray(x)[None], scenarios)
    if supervisor is True:
        supervisor = Supervisor()
    elif supervisor is False:
        supervisor = None
    if supervisor is not None:
        check_positive("supervisor.speed", np.asarray(supervisor.speed))
        check_positive("supervisor.min_duration", np.asarray(supervisor.min_duration))
        check_positive_int("supervisor.period", supervisor.period)
    metrics, signals = run_batch(arm, params, scen, n_steps, record, dtype, supervisor=supervisor)
    if supervisor is not None:
        metrics = with_optimal_error(metrics, scen, arm)
    if not batch:
        metrics = jax.tree_util.tree_map(lambda x: x[0], metrics)
    if not record:
        return metrics
    t = jnp.arange(n_steps, dtype=dtype) * jnp.asarray(params.dt, dtype)
    traj = Trajectory(t=t, **signals)
    if not batch:
        traj = dataclasses.replace(jax.tree_util.tree_map(lambda x: x[0], traj), t=t)
    return metrics, traj
