"""One scenario's pure step and the scan over time, batched with ``vmap`` at the edge.

Order of one sample ``n``: measure ``y_n``; set point ``v_n``; controller ``u_n``; residual
generator (``jaxfdi.residuals``: the paper's observer ``x_c1,n`` by default, its model
stepped to ``n + 1``); plant step to ``n + 1``; detection on the residual (and on the gripper
residual when the FDI structure uses ``X_g``). In the carry and the signals ``x_c1`` names the
residual of whichever generator runs. Metrics are streamed in the carry (memory
independent of the horizon); ``record=True`` also returns the signals. ``Features`` are static
switches set from the batch: what a batch does not use is not computed.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi.core.arm import Arm, forward_kinematics, joint_positions, tip_and_jacobian_of, turns_onto
from jaxfdi.core.control import pi_control
from jaxfdi.core.detection import DetectorState, detector_init, detector_update, summarize
from jaxfdi.core.diagnosis import GripperState, diagnose, gripper_init, gripper_update, measured_joints, true_class, uses_gripper
from jaxfdi.core.faults import fault_level
from jaxfdi.core.sensors import GRIPPER_CHANNELS, encoder_reading, gripper_offset, normals, sensor_fault_active, stream_key
from jaxfdi.fusion import DIRECT, Layout, materialize
from jaxfdi.plants import advance_plant, initial_state, is_servo, step_consts
from jaxfdi.sim.lanes import columns, from_lanes, lane_map, lane_params, to_lanes
from jaxfdi.sim.params import SimParams
from jaxfdi.sim.records import Metrics, Scenario
from jaxfdi.sim.supervisor import Plan, initial_plan, outcome, setpoint


class Features(NamedTuple):
    """Static switches of the step, set from the batch by ``simulate``; each off costs nothing.

    noise: encoder noise is drawn and the noise-free twin of the observer runs.
    timing: the fault model beyond a common abrupt onset: per-joint starts, clearing, incipient
      ramps and eq. 10's mix reading of partial faults.
    sensors: sensor faults.
    partial: partial faults (0 < k < 1): the sticking estimate ``k_hat_sticking`` is streamed.
    layout: the program's ``jaxfdi.fusion.Layout`` (kernel boundaries, the coupled arm's RK4
      stages written out, the emitters): ``simulate`` passes ``fusion.SIMULATOR`` by default,
      the tuner ``fusion.PLAIN``.
    accommodate: the supervisor acts on the diagnosis (supervisor on, ``X_g`` in the outputs):
      the virtual encoders are estimated and may stand in for a reading in the loop.
    probe: the supervisor probes its locked joints (``Supervisor.probe`` > 0): the probe's
      triangle wave is in their set points and their readings' swing since the lock is streamed.
    """

    noise: bool = True
    timing: bool = False
    sensors: bool = False
    partial: bool = False
    layout: Layout = DIRECT
    accommodate: bool = False
    probe: bool = False


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SimState:
    """Carry of one scenario's scan."""

    x: tuple  # n plant state components, each (J,); x[0] is the joint angle
    z: jax.Array  # (J,) controller integral
    gen: object  # the residual generator's state (the observer's: model state and residual integral)
    det: DetectorState
    onset_step: jax.Array  # (J,) first sample with t_n >= each joint's fault start (() when they share one), n_steps if none yet
    theta_block: jax.Array  # (J,) true angle at onset (the blocking position theta_0)
    # noise-free twin of the generator (same commands, true angles): its statistic on a
    # faulty joint after onset is the fault's signature, which defines excitation
    gen_clean: object
    signature: jax.Array  # (J,) peak of the twin's statistic on faulty joints after onset
    noise_peak: jax.Array  # (J,) peak of |x_c1 - twin x_c1| (the noise part) there
    khat_num: jax.Array  # (J,)
    khat_den: jax.Array  # (J,)
    peak_healthy: jax.Array  # (J,)
    # y_n and v_n ride in the carry, computed at the end of the previous sample: XLA would
    # otherwise recompute them inside every fusion that reads them (slower; docs/performance.md).
    # Without noise and sensor faults y_n is the true angle: not carried (None), which saves
    # XLA two copies of it per sample.
    y: jax.Array | None  # (J,) encoder reading of this sample
    v: jax.Array  # (J,) set point of this sample
    plan: Plan  # the move being followed (changed by the supervisor)
    motion: jax.Array  # (J,) joint travel so far, rad
    # the fields below are None when their Features switch (or the outputs) leave them out
    theta_r: jax.Array | None = None  # (J,) joint output (timing: differs from x[0] under the mix reading)
    held: jax.Array | None = None  # (J,) true angle at each encoder fault's onset (sensors)
    sensor_step: jax.Array | None = None  # (J,) first sample of each encoder fault (sensors)
    gripper: GripperState | None = None  # the gripper residual (X_g in the outputs)
    sticking: tuple | None = None  # (partial) previous increment and command, and the sums of sticking_estimate
    # accommodate: the filtered correction (J,) rad from each reading to the angle X_g implies
    # and its rate (J,) rad/s (the virtual encoders), which encoders the loop has replaced by
    # it (J,) and since when ()
    virtual: tuple | None = None
    replaced: jax.Array | None = None
    replace_step: jax.Array | None = None
    # probe: the lowest and highest reading (J,) each since the plan was made, the joints whose
    # lock was released (J,) and the first release ()
    swing: tuple | None = None
    released: jax.Array | None = None
    release_step: jax.Array | None = None


def sample_inputs(params: SimParams, scenario: Scenario, key, theta, n, plan: Plan, noise: bool = True, held=None, probe: bool = False):
    """Encoder reading ``y_n`` and set point ``v_n`` of sample ``n`` for true angles ``theta (J,)``
    (or a batch in the lane layout, (J, B)) and the move ``plan`` being followed. ``noise``
    (static) False: no noise is drawn (the batch has none), ``y_n = theta``, the same numbers as
    zero noise. ``held (J,)`` (sensor faults on): the angles stuck encoders show; the reading
    then carries the sensor faults. ``probe`` (static): the plan's probe is in the set point."""
    dtype = theta.dtype
    t = jnp.asarray(n).astype(dtype) * params.dt
    clean = theta if held is None else encoder_reading(scenario.sensor, t, theta, held)
    y = clean + scenario.encoder_noise * normals(key, n, 0, theta.shape[0], dtype) if noise else clean
    v = setpoint(plan, t, joints_first=theta.ndim > 1, probe=probe)
    return y, v


def joint_output(state: SimState):
    """The joints' true output angles (J,) of a carry (``theta_r`` under eq. 10's mix reading)."""
    return state.x[0] if state.theta_r is None else state.theta_r


def reading(state: SimState):
    """The encoder reading ``y_n`` (J,) of a carry: the true angle when it is not carried."""
    return joint_output(state) if state.y is None else state.y


def loop_reading(state: SimState):
    """The angles (J,) the PI loop acts on: the readings, with the virtual encoder in place of
    each reading the supervisor replaced. The FDI structure keeps the readings themselves."""
    y = reading(state)
    return y if state.replaced is None else jnp.where(state.replaced, y + state.virtual[0], y)


def init_state(params: SimParams, scenario: Scenario, key, n_steps: int, features: Features = Features()) -> SimState:
    """Plant and model at rest at the start configuration (unbatched scenario); ``features``
    as in ``step``."""
    theta = scenario.theta_start
    n_joints = theta.shape[-1]
    zeros = jnp.zeros(n_joints, theta.dtype)
    x = initial_state(scenario.plant, theta)
    model = params.observer.model
    generator = params.generator
    gen = generator.init(model, generator.consts(model, step_consts(model), params.dt), theta)
    plan = initial_plan(scenario)
    never = jnp.full(n_joints, n_steps, jnp.int32)
    held = theta if features.sensors else None
    y, v = sample_inputs(params, scenario, key, theta, 0, plan, features.noise, held, features.probe)
    return SimState(
        x=x,
        z=zeros,
        gen=gen,
        det=detector_init(n_joints, n_steps, theta.dtype),
        onset_step=never if features.timing else jnp.asarray(n_steps, jnp.int32),  # one start for all joints: a scalar
        theta_block=jnp.full(n_joints, jnp.nan, theta.dtype),
        gen_clean=gen,
        signature=jnp.full(n_joints, -jnp.inf, theta.dtype),
        noise_peak=zeros,
        khat_num=zeros,
        khat_den=zeros,
        peak_healthy=zeros,
        y=y if features.noise or features.sensors else None,  # else y_n is the true angle
        v=v,
        plan=plan,
        motion=zeros,
        theta_r=theta if features.timing else None,
        held=held,
        sensor_step=jnp.where(scenario.sensor.onset <= 0, 0, never) if features.sensors else None,
        gripper=gripper_init(n_joints, n_steps, theta.dtype) if uses_gripper(params.diagnosis) else None,
        sticking=(zeros,) * 7 if features.partial else None,
        virtual=(zeros, zeros) if features.accommodate else None,
        replaced=jnp.zeros(n_joints, bool) if features.accommodate else None,
        replace_step=jnp.asarray(n_steps, jnp.int32) if features.accommodate else None,
        swing=(y, y) if features.probe else None,
        released=jnp.zeros(n_joints, bool) if features.probe else None,
        release_step=jnp.asarray(n_steps, jnp.int32) if features.probe else None,
    )


class Sample(NamedTuple):
    """What every stage of one sample reads (``step`` builds it; nothing here is carried)."""

    params: SimParams
    lp: SimParams  # params with the per-joint gains as (J, 1) columns in the lane layout
    scenario: Scenario
    consts: tuple  # rollout_consts
    n: jax.Array  # () int32 sample counter
    n_steps: int
    t: jax.Array  # () s
    features: Features
    lanes: bool  # a batch in the lane layout, (J, B)
    per_scenario: Callable  # a one-scenario function over the lanes (or a plain call)
    boundary: Callable  # jaxfdi.fusion.materialize with the layout and a runtime-true predicate


class GeneratorStage(NamedTuple):
    """The residual generator's functions for one sample (``generator_stage``)."""

    fdi_angles: Callable  # (readings, gen state) -> the FDI structure's angles
    update: Callable  # (gen state, angles, u) -> (gen state, residual)
    angle: Callable  # gen state -> its angles
    margin: Callable  # gen state -> the state-dependent part of the threshold, or None


def control(c: Sample, state: SimState):
    """The PI command ``u_n`` (V) and the next controller integral (eq. 2)."""
    dt = c.params.dt
    return c.boundary(lambda v_, y_, z_: pi_control(c.lp.controller, v_ - y_, z_, dt), state.v, loop_reading(state), state.z)


def generator_stage(c: Sample) -> GeneratorStage:
    """The generator of ``params`` on this sample's layout: element-wise ones run on the lanes
    directly, the others per scenario; the FDI structure's angles are the encoders it uses and
    the generator's own angle on the others."""
    params, lp, dt, layout = c.params, c.lp, c.params.dt, c.features.layout
    generator, model = params.generator, params.observer.model
    gen_consts = c.consts[4]
    if generator.elementwise(model):
        lane_consts = columns(gen_consts) if c.lanes else gen_consts
        update = lambda g_, y_, u_: lp.generator.update(lp.observer, lane_consts, g_, y_, u_, dt, layout)  # noqa: E731
        angle = generator.angle
        margin = lambda g_: lp.generator.margin(lp.observer, lane_consts, g_)  # noqa: E731
    else:
        one = lambda g_, y_, u_: generator.update(params.observer, gen_consts, g_, y_, u_, dt, layout)  # noqa: E731
        update = lambda g_, y_, u_: c.per_scenario(one, g_, y_, u_)  # noqa: E731
        angle = lambda g_: c.per_scenario(generator.angle, g_)  # noqa: E731
        margin = lambda g_: c.per_scenario(lambda s_: generator.margin(params.observer, gen_consts, s_), g_)  # noqa: E731
    margin = margin if generator.has_margin else (lambda g_: None)
    measured = measured_joints(params.diagnosis, np.shape(params.observer.k_r)[-1])
    if all(measured):
        return GeneratorStage(lambda y_, g_: y_, update, angle, margin)
    mask = jnp.asarray(measured).reshape((len(measured),) + (1,) * c.lanes)
    return GeneratorStage(lambda y_, g_: jnp.where(mask, y_, angle(g_)), update, angle, margin)


def fault_schedule(c: Sample, state: SimState, theta):
    """The actuator fault this sample (eq. 10-12): ``(scheduled, k_active, first, theta_block,
    mixing)``; ``mixing`` (eq. 10's mix reading) is None without the extended fault model."""
    scenario = c.scenario
    if c.features.timing:
        scheduled = c.t >= c.consts[3]
        k_active = fault_level(scenario.fault, c.t, c.consts[3], scenario.clear, scenario.ramp)
    else:
        scheduled = c.t >= scenario.onset
        k_active = jnp.where(scheduled, scenario.fault, 0.0)
    first = scheduled & (state.onset_step == c.n_steps)
    theta_block = jnp.where(first, theta, state.theta_block)
    # eq. 10's mix reading: the actuator runs free, the joint shows (1 - k) theta + k theta_0
    mixing = (scenario.mix & (k_active > 0)) if c.features.timing else None
    return scheduled, k_active, first, theta_block, mixing


def plant_stage(c: Sample, state: SimState, u, k_active, mixing, theta_block):
    """The real joints to ``n + 1``: ``(x, theta_next)`` (the output under the mix reading)."""
    plant, coeffs, dt, layout = c.scenario.plant, c.consts[1], c.params.dt, c.features.layout
    k_plant = k_active if mixing is None else jnp.where(mixing, 0.0, k_active)
    if is_servo(plant):
        x = c.boundary(lambda c_, x_, u_, k_: advance_plant(plant, c_, x_, u_, k_, dt, layout), coeffs, state.x, u, k_plant)
    else:
        x = c.per_scenario(lambda m, c_, x_, u_, k_: advance_plant(m, c_, x_, u_, k_, dt, layout), plant, coeffs, state.x, u, k_plant)
    return x, (x[0] if mixing is None else jnp.where(mixing, (1 - k_active) * x[0] + k_active * theta_block, x[0]))


def sensor_stage(c: Sample, state: SimState, k_active, theta_next):
    """Which joints are faulty now (actuator or encoder) and the encoder faults' bookkeeping:
    ``(faulty_now, held, sensor_step)``."""
    faulty_now = k_active > 0
    held, sensor_step = state.held, state.sensor_step
    if c.features.sensors:
        sf = c.scenario.sensor
        t_next = (c.n + 1).astype(theta_next.dtype) * c.params.dt
        faulty_now = faulty_now | (sensor_fault_active(sf) & (c.t >= sf.onset))
        start_next = (t_next >= sf.onset) & (sensor_step == c.n_steps)
        held = jnp.where(start_next, theta_next, held)
        sensor_step = jnp.where(start_next, c.n + 1, sensor_step)
    return faulty_now, held, sensor_step


def twin_stage(c: Sample, g: GeneratorStage, state: SimState, theta, u, x_c1, gen, faulty_now):
    """The fault's signature as the FDI structure sees it: the noise-free twin of the generator
    (the noise-free readings, the same commands). ``(gen_clean, x_c1_clean, noise_peak)``."""
    if not c.features.noise:
        return gen, x_c1, state.noise_peak
    clean = theta if state.held is None else encoder_reading(c.scenario.sensor, c.t, theta, state.held)
    gen_clean, x_c1_clean = c.boundary(g.update, state.gen_clean, g.fdi_angles(clean, state.gen_clean), u)
    return gen_clean, x_c1_clean, jnp.maximum(state.noise_peak, jnp.where(faulty_now, jnp.abs(x_c1 - x_c1_clean), 0.0))


def gripper_stage(c: Sample, state: SimState, arm: Arm, theta, y_fdi):
    """The gripper residual ``r_g = X_g - T(y)`` and its detector (fig. 6), when it is in the
    outputs: ``(gripper state, virtual)``, ``virtual`` the virtual encoders' filtered
    corrections and their rates, (J,) each (``Features.accommodate``, else None): each
    joint's ``turns_onto`` the measured gripper, tracked at ``DiagnosisSettings.virtual_time``."""
    if state.gripper is None:
        return None, None
    params, n, n_steps, features = c.params, c.n, c.n_steps, c.features

    def one(scen, key_, theta_, y_, g):
        points = joint_positions(arm, y_)  # one set of cos/sin for T(y), its Jacobian and the turns
        tip, jac = tip_and_jacobian_of(points)
        measured = gripper_measurement(arm, scen, key_, theta_, c.t, n, features)
        g = gripper_update(params.diagnosis, params.detector.hold, g, measured - tip, jac, n, n_steps)
        return (g, turns_onto(points, measured)) if features.accommodate else (g, None)

    g, turns = c.per_scenario(one, c.scenario, c.consts[0], theta, y_fdi, state.gripper)
    if turns is None:
        return g, None
    # a critically damped tracker of the correction and its rate (natural frequency
    # 1 / virtual_time): no lag behind a drift's ramp, as a plain low-pass would have
    w = jnp.minimum(params.dt / params.diagnosis.virtual_time, 0.5).astype(turns.dtype)
    correction, rate = state.virtual
    predicted = correction + rate * params.dt
    error = turns - predicted
    return g, (predicted + 2 * w * error, rate + w * w / params.dt * error)


def sample_context(params: SimParams, scenario: Scenario, consts, n, n_steps: int, features: Features, lanes: bool, dtype) -> Sample:
    """The ``Sample`` of sample ``n`` (lanes: a batch in the lane layout)."""
    return Sample(
        params=params,
        lp=lane_params(params) if lanes else params,
        scenario=scenario,
        consts=consts,
        n=n,
        n_steps=n_steps,
        t=n.astype(dtype) * params.dt,
        features=features,
        lanes=lanes,
        per_scenario=lane_map if lanes else (lambda f, *args: f(*args)),
        # the command, the generator's update and the plant step are each read by several of
        # the sample's kernels: computed once (jaxfdi.fusion)
        boundary=functools.partial(materialize, features.layout, params.dt > 0),
    )


def step(params: SimParams, scenario: Scenario, consts, state: SimState, n, n_steps: int, features: Features = Features(), arm: Arm | None = None):
    """One sample of one scenario: returns ``(next_state, signals)`` (signals as a dict).

    Stages in order: control, generator, fault and plant, detection, sensors, the noise-free
    twin, next readings, gripper, sticking estimate, bookkeeping. The same code steps a batch
    in the lane layout (``jaxfdi.sim.lanes``: ``scenario``, ``consts`` and ``state`` with the
    scenario axis last, (J, B)), which the rollout uses. ``consts = rollout_consts(params,
    scenario)``, computed once per rollout outside the scan. ``features`` (static) turn off
    what the batch does not use, with the same results: with ``noise`` off no draws and no
    noise-free twin of the observer (it equals the observer). ``arm`` is needed when the FDI
    structure uses the gripper (``params.diagnosis.outputs``).
    """
    theta = joint_output(state)
    lanes = theta.ndim > 1
    c = sample_context(params, scenario, consts, n, n_steps, features, lanes, theta.dtype)
    u, z = control(c, state)
    g = generator_stage(c)
    y_fdi = g.fdi_angles(reading(state), state.gen)
    gen, x_c1 = c.boundary(g.update, state.gen, y_fdi, u)  # x_c1: the residual of any generator
    scheduled, k_active, first, theta_block, mixing = fault_schedule(c, state, theta)
    x, theta_next = plant_stage(c, state, u, k_active, mixing, theta_block)
    det = detector_update(c.lp.detector, state.det, x_c1, u, y_fdi, n, n_steps, g.margin(gen))
    faulty_now, held, sensor_step = sensor_stage(c, state, k_active, theta_next)
    gen_clean, x_c1_clean, noise_peak = twin_stage(c, g, state, theta, u, x_c1, gen, faulty_now)
    clean_stat = jnp.abs(x_c1_clean) - c.lp.detector.effort_gain * det.effort
    if params.generator.has_margin:
        clean_stat = clean_stat - g.margin(gen_clean)
    driven = scheduled & (jnp.abs(u) >= params.detector.drive_level)
    healthy = ~faulty_now if features.timing or features.sensors else (~scheduled) | (scenario.fault == 0)
    y_next, v_next = sample_inputs(params, scenario, consts[0], theta_next, n + 1, state.plan, features.noise, held, features.probe)
    sticking = state.sticking
    if sticking is not None:
        use = driven & (n > state.onset_step)
        sticking = sticking_update(columns(consts[2]) if lanes else consts[2], sticking, g.fdi_angles(y_next, gen) - y_fdi, u, use)
    offset = params.generator.offset_estimate  # eq. 9's k_hat applies
    gripper, virtual = gripper_stage(c, state, arm, theta, y_fdi)
    next_state = SimState(
        x=x,
        z=z,
        gen=gen,
        det=det,
        onset_step=jnp.where(first, n, state.onset_step),
        theta_block=theta_block,
        gen_clean=gen_clean,
        signature=jnp.maximum(state.signature, jnp.where(faulty_now, clean_stat, -jnp.inf)),
        noise_peak=noise_peak,
        khat_num=state.khat_num + jnp.where(driven, -x_c1 * u, 0.0) if offset else state.khat_num,
        khat_den=state.khat_den + jnp.where(driven, u * u, 0.0) if offset else state.khat_den,
        peak_healthy=jnp.maximum(state.peak_healthy, jnp.where(healthy, det.stat, 0.0)),
        y=None if state.y is None else y_next,
        v=v_next,
        plan=state.plan,
        motion=state.motion + jnp.abs(theta_next - theta),
        theta_r=None if state.theta_r is None else theta_next,
        held=held,
        sensor_step=sensor_step,
        gripper=gripper,
        sticking=sticking,
        virtual=virtual,
        replaced=state.replaced,
        replace_step=state.replace_step,
        swing=None if state.swing is None else (jnp.minimum(state.swing[0], y_next), jnp.maximum(state.swing[1], y_next)),
        released=state.released,
        release_step=state.release_step,
    )
    signals = dict(
        setpoint=state.v, theta=theta, measured=reading(state), theta_model=g.angle(state.gen), u=u, x_c1=x_c1, stat=det.stat, alarm=det.alarm_step <= n
    )
    return next_state, signals


def gripper_measurement(arm: Arm, scenario: Scenario, key, theta, t, n, features: Features):
    """The gripper sensor ``X_g (2,)`` m at sample ``n``: the true tip for joint outputs
    ``theta (J,)``, its noise (the same draws recorded and streamed) and, with sensor faults
    on, its bias."""
    tip = forward_kinematics(arm, theta)
    if features.noise:
        tip = tip + scenario.gripper_noise * normals(key, n, GRIPPER_CHANNELS, 2, theta.dtype)
    if features.sensors:
        tip = tip + gripper_offset(scenario.sensor, t)
    return tip


def sticking_update(model_coeffs, sums: tuple, increment, u, use):
    """One sample of the sticking estimate (see ``jaxfdi.core.detection.sticking_estimate``):
    ``sums = (previous increment, previous command, s11, s12, s22, r1, r2)``, each (J,)."""
    if not isinstance(model_coeffs, tuple) or len(model_coeffs[1]) != 2:  # only for the 2-state servo model
        return sums
    (a, b) = model_coeffs
    d_prev, u_prev, s11, s12, s22, r1, r2 = sums
    phi1 = b[0] * u + a[1][1] * d_prev
    phi2 = (a[0][1] * b[1] - a[1][1] * b[0]) * u_prev
    w = jnp.where(use, 1.0, 0.0).astype(u.dtype)
    return (increment, u, s11 + w * phi1 * phi1, s12 + w * phi1 * phi2, s22 + w * phi2 * phi2, r1 + w * increment * phi1, r2 + w * increment * phi2)


def rollout_consts(params: SimParams, scenario: Scenario):
    """``(noise key, plant constants, model constants, fault start (J,) s, generator
    constants)`` of one scenario (``step_consts``, the generator's ``consts``; the start is
    ``onset + stagger``)."""
    model = step_consts(params.observer.model)
    gen = params.generator.consts(params.observer.model, model, params.dt)
    return stream_key(scenario.seed), step_consts(scenario.plant), model, scenario.onset + scenario.stagger, gen


def rollout_setup(arm: Arm, params: SimParams, scenarios: Scenario, n_steps: int, features: Features = Features()):
    """What a local batch of ``b`` scenarios (leading axis) starts from: ``(consts, targets,
    state0)``, the scenario-dependent ``rollout_consts`` (key, plant constants, fault start),
    the target tips (b, 2) m and the initial carry (b, ...)."""
    consts = jax.vmap(rollout_consts, in_axes=(None, 0), out_axes=(0, 0, None, 0, None))(params, scenarios)
    targets = jax.vmap(forward_kinematics, in_axes=(None, 0))(arm, scenarios.theta_goal)
    state0 = jax.vmap(functools.partial(init_state, features=features), in_axes=(None, 0, 0, None))(params, scenarios, consts[0], n_steps)
    return (consts[0], consts[1], consts[3]), targets, state0


def lane_consts(params: SimParams, batched: tuple) -> tuple:
    """The scan's constants (``rollout_consts``' order) from ``rollout_setup``'s batched ones
    already in the lane layout; the model's and the generator's constants do not depend on the
    scenario: not batched."""
    model = step_consts(params.observer.model)
    return batched[0], batched[1], model, batched[2], params.generator.consts(params.observer.model, model, params.dt)


def scan_samples(
    arm: Arm,
    params: SimParams,
    lane_scen: Scenario,
    lane_consts: tuple,
    state: SimState,
    n0,
    length: int,
    n_steps: int,
    record: bool,
    features: Features = Features(),
):
    """``length`` samples (static) from sample ``n0`` (() int32) of a local batch in the lane
    layout (``to_lanes``, ``lane_consts``; ``state`` too): the scan over time, outside the ``vmap`` of the
    per-scenario ``step``. Returns the carry after the last sample and, if ``record``, the
    per-sample signals of ``Trajectory`` as (length, ..., b) arrays."""
    measured = jnp.asarray(measured_joints(params.diagnosis, arm.n_joints))[:, None]

    def body(carry, _):
        state, n = carry  # the sample counter rides in the carry: no (length,) input array
        state, signals = step(params, lane_scen, lane_consts, state, n, n_steps, features, arm)
        if not record:
            return (state, n + 1), None
        tip = functools.partial(forward_kinematics, arm)
        signals["tip"] = lane_map(tip, signals["theta"])
        t = n.astype(signals["theta"].dtype) * params.dt
        signals["gripper"] = lane_map(lambda sc, k, th: gripper_measurement(arm, sc, k, th, t, n, features), lane_scen, lane_consts[0], signals["theta"])
        fdi = jnp.where(measured, signals["measured"], signals["theta_model"])
        signals["gripper_residual"] = signals["gripper"] - lane_map(tip, fdi)
        return (state, n + 1), signals

    # the lanes broadcast per-scenario scalars (B,) against (J, B) on purpose
    with jax.numpy_rank_promotion("allow"):
        (final, _), signals = jax.lax.scan(body, (state, jnp.asarray(n0, jnp.int32)), None, length=length)
    return final, signals


def batch_signals(signals: dict) -> dict:
    """Recorded signals from the scan's (N, ..., b) to the batch's (b, N, ...)."""
    return jax.tree_util.tree_map(lambda x: jnp.moveaxis(x, -1, 0), signals)


def rollout(arm: Arm, params: SimParams, scenarios: Scenario, n_steps: int, record: bool, features: Features = Features()):
    """Runs a local batch of ``b`` scenarios (leading axis) for ``n_steps`` samples without the
    supervisor (``features`` static, see ``step``; ``jaxfdi.sim.segments`` runs it with one).
    Returns ``Metrics`` (b, ...) and, if ``record``, the per-sample signals of ``Trajectory``
    as (b, N, ...) arrays."""
    consts, targets, state0 = rollout_setup(arm, params, scenarios, n_steps, features)
    lane_scen, batched = to_lanes((scenarios, consts))
    final, signals = scan_samples(arm, params, lane_scen, lane_consts(params, batched), to_lanes(state0), 0, n_steps, n_steps, record, features)
    metrics = jax.vmap(finish, in_axes=(None, None, 0, 0, 0, None))(arm, params, scenarios, from_lanes(final), targets, n_steps)
    return metrics, (batch_signals(signals) if record else None)


def step_time(step, dt, n_steps: int, dtype):
    """The time in s of a sample counter ``step`` (), nan where it is ``n_steps`` (never) or not
    streamed (None)."""
    if step is None:
        return jnp.asarray(jnp.nan, dtype)
    return jnp.where(step < n_steps, step.astype(dtype) * dt, jnp.nan)


def finish(arm: Arm, params: SimParams, scenario: Scenario, final: SimState, target, n_steps: int) -> Metrics:
    """Metrics of one scenario from its final carry (the optimal error is filled in later by
    ``with_optimal_error``: it needs the exact kinematics, which take long to compile)."""
    final_theta = joint_output(final)
    dtype = final_theta.dtype
    never = jnp.asarray(n_steps, jnp.int32)
    # a joint is faulty from its actuator's start (k > 0) or its encoder fault's onset, whichever first
    start = jnp.where(scenario.fault > 0, final.onset_step, never)
    encoder = jnp.zeros_like(scenario.fault, bool)
    if final.sensor_step is not None:
        encoder = sensor_fault_active(scenario.sensor) & (final.sensor_step < n_steps)
        start = jnp.minimum(start, jnp.where(encoder, final.sensor_step, never))
    code, done = diagnose(params.diagnosis, final.det.alarm_step, final.gripper, n_steps)
    horizon = jnp.asarray(n_steps, dtype) * params.dt
    grip = jnp.any(scenario.sensor.gripper_bias != 0) & (scenario.sensor.gripper_onset < horizon)
    truth = true_class((scenario.fault > 0) & (final.onset_step < n_steps), encoder, grip)
    first_start = jnp.min(jnp.where(start < n_steps, start, never))
    fdi = summarize(
        settings=params.detector,
        faulty_joint=start < n_steps,
        onset_step=start,
        det=final.det,
        signature=final.signature,
        noise_peak=final.noise_peak,
        theta_block=final.theta_block,
        khat_num=final.khat_num,
        khat_den=final.khat_den,
        sticking=final.sticking,
        peak_healthy=final.peak_healthy,
        diagnosis=code,
        diagnosis_step=done,
        truth=truth,
        gripper_peak=jnp.asarray(jnp.nan, dtype) if final.gripper is None else final.gripper.peak,
        first_fault_step=first_start,
        dt=params.dt,
        n_steps=n_steps,
    )
    supervision = outcome(
        final.plan,
        final_theta=final_theta,
        final_tip=forward_kinematics(arm, final_theta),
        goal_tip=target,
        optimal_error=jnp.asarray(jnp.nan, dtype),
        onset_time=jnp.min(final.onset_step).astype(dtype) * params.dt,
        motion=final.motion,
        replaced=jnp.zeros(final_theta.shape, bool) if final.replaced is None else final.replaced,
        replace_time=step_time(final.replace_step, params.dt, n_steps, dtype),
        releases=jnp.asarray(0, jnp.int32) if final.released is None else jnp.sum(final.released).astype(jnp.int32),
        release_time=step_time(final.release_step, params.dt, n_steps, dtype),
    )
    return Metrics.combine(fdi, supervision)
