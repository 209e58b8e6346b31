"""The gripper position in the FDI structure (section 5, fig. 6) and the diagnosis logic.

Beside the per-joint ``x_c1`` of fig. 2, the kinematic parity ``r_g = X_g - T(y)`` checks that
the gripper sensor and the encoders agree (``T`` the forward kinematics; on a joint whose
encoder the FDI structure does not use, the model's angle stands in for ``y``). An actuator
fault moves the real joint, which encoders and gripper both see, so it leaves ``r_g`` at zero;
an encoder fault on joint ``i`` moves ``r_g`` along the Jacobian column ``J_i``; a gripper bias
moves it by a constant. Which residuals fire, and how ``r_g`` evolves over a short window after
its alarm, give one **diagnosis** per scenario:

* ``x_c1,i`` alone, and ``r_g`` silent for ``wait`` samples after it: actuator ``i``;
* ``x_c1,i`` and ``r_g`` within ``wait`` samples: encoder ``i``;
* ``r_g`` first (an encoder bias or stuck reading would have moved ``x_c1`` at once, so an
  encoder here is a slow drift): two-parameter least-squares fits of ``r_g`` over ``window``
  samples to each hypothesis, encoder ``j`` (``r_g = J_j (d_0 + d_1 tau)``, which must grow:
  ``d_1 W / d_0 >= MIN_GROWTH``) and gripper bias (``r_g = b``); the best fit wins if its
  residual sum of squares is below the runner-up's by ``fit_margin`` times its own residual
  variance;
* ``x_c1`` on several joints at once with ``r_g`` (a coupled arm, whose residuals all read one
  encoder's step as accelerations of the links it couples into): the encoder whose Jacobian
  column best fits a constant ``r_g`` over ``window`` samples (``r_g = J_j d``), if clearly
  better than the runner-up, else ``ambiguous``; an actuator fault leaves ``r_g`` at zero;
* ``x_c1`` on several joints, before the decision or later in the run: ``multiple``;
* anything the chosen outputs cannot tell apart: ``ambiguous`` (never a confident guess). With
  the encoders alone, an actuator and an encoder fault on the same joint both move only
  ``x_c1,i``: ambiguous. With ``X_g`` every single actuator and encoder fault is isolable.
  With ``X_g`` but an encoder left out, the model's open-loop angle of that joint enters
  ``r_g``: its silence no longer clears an encoder and its shape no longer points at one
  sensor, so only ``x_c1,i`` with ``r_g`` (encoder ``i``) stays a definite answer.

The residual's alarm and the fit sums stream in the carry; the decision is taken from them at
the end of the run (``diagnose``), with its time.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi._validation import param

GRIPPER = "gripper"


def output_names(n_joints: int) -> tuple:
    """The measurable outputs: ``theta1`` ... ``thetaJ`` (encoders, ``theta_ir``) and ``gripper`` (``X_g``)."""
    return tuple(f"theta{i + 1}" for i in range(n_joints)) + (GRIPPER,)


def class_names(n_joints: int) -> tuple:
    """Diagnosis classes by code: ``none``, actuators ``A1..AJ``, encoders ``E1..EJ``, the
    gripper sensor ``G``, ``multiple`` (several joints) and ``ambiguous``."""
    return ("none",) + tuple(f"A{i + 1}" for i in range(n_joints)) + tuple(f"E{i + 1}" for i in range(n_joints)) + ("G", "multiple", "ambiguous")


def code_of(name: str, n_joints: int) -> int:
    """The code of a class name (``class_names``)."""
    return class_names(n_joints).index(name)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DiagnosisSettings:
    """Which outputs the FDI structure uses, the gripper residual's alarm and the decision logic.

    Attributes:
      outputs: static tuple of output names (``output_names``), or ``None`` for every encoder
        and no gripper (fig. 2). Changing it compiles a new program.
      gripper_threshold: () alarm level on ``|r_g|`` in m (``hold`` consecutive samples, the
        detector's).
      window: () int, samples of ``r_g`` after its alarm fitted to the hypotheses (>= 2).
      wait: () int, samples after an ``x_c1`` alarm during which an ``r_g`` alarm makes it an
        encoder fault (>= 0): it must cover the time a drifting encoder's ``r_g`` takes to
        reach ``h_g`` (``h_g / (lever x drift rate)``: 220 ms for 6.5 mm at 0.05 rad/s on the
        0.6 m last link).
      fit_margin: () > 0, how much better the best hypothesis must fit than the runner-up: the
        difference of their residual sums of squares over the window, in units of the best fit's
        residual variance per number (a likelihood-ratio margin; 25 is about 5 sigma).
      virtual_time: () s, the time scale of the virtual encoders' filter (with the supervisor
        on and ``X_g`` in the outputs): the correction that turns a reading into the angle
        ``X_g`` implies (``jaxfdi.core.arm.turns_onto``) is tracked, with its rate, by a
        critically damped second-order filter of natural frequency ``1 / virtual_time``
        before the loop may use it in place of an encoder diagnosed faulty. Longer: less
        gripper noise in the loop, but a stuck encoder puts the whole motion into the
        correction, and the loop then closes through the filter's lag (50 ms left stuck
        encoders tens of mm off; 10 ms ends biased, stuck and drifting encoders within 0.5 mm
        at the 95th percentile on a 360-run check).
    """

    gripper_threshold: jax.Array = param(
        lo=0.0, lo_open=True, unit="m", doc="alarm level of the gripper residual |r_g|", default_factory=lambda: np.float64(4e-3)
    )
    window: jax.Array = param(lo=2, integer=True, unit="samples", doc="samples of r_g fitted after its alarm", default_factory=lambda: np.int32(100))
    wait: jax.Array = param(
        lo=0,
        integer=True,
        unit="samples",
        doc="samples after an x_c1 alarm in which an r_g alarm makes it an encoder fault",
        default_factory=lambda: np.int32(250),
    )
    fit_margin: jax.Array = param(
        lo=0.0,
        lo_open=True,
        unit="residual variances",
        doc="how much better the best diagnosis hypothesis must fit than the runner-up",
        default_factory=lambda: np.float64(25.0),
    )
    virtual_time: jax.Array = param(
        lo=0.0,
        lo_open=True,
        unit="s",
        doc="time constant of the virtual encoders' filter (supervisor on, gripper in the outputs)",
        default_factory=lambda: np.float64(0.01),
    )
    outputs: tuple | None = dataclasses.field(default=None, metadata=dict(static=True))


def measured_joints(settings: DiagnosisSettings, n_joints: int) -> tuple:
    """Static (J,) tuple of bools: the encoders the FDI structure uses."""
    if settings.outputs is None:
        return (True,) * n_joints
    return tuple(name in settings.outputs for name in output_names(n_joints)[:-1])


def uses_gripper(settings: DiagnosisSettings) -> bool:
    return settings.outputs is not None and GRIPPER in settings.outputs


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class GripperState:
    """Streaming state of the gripper residual of one scenario.

    ``count`` consecutive samples with ``|r_g| > h_g``, ``alarm_step`` the first alarm
    (``n_steps`` if none), ``peak`` the largest ``|r_g|`` of the run (for calibration); over the
    ``window`` samples from the alarm on: ``r_sum (2,)``, ``rr`` (sum of ``|r_g|^2``) and, per
    joint (J,), the normal equations of the fit ``r_g = J_j (d_0 + d_1 tau)``: ``a00, a01, a11``
    (sums of ``|J_j|^2 (1, tau, tau^2)``) and ``b0, b1`` (sums of ``J_j . r_g (1, tau)``).
    """

    count: jax.Array
    alarm_step: jax.Array
    peak: jax.Array
    r_sum: jax.Array
    rr: jax.Array
    a00: jax.Array
    a01: jax.Array
    a11: jax.Array
    b0: jax.Array
    b1: jax.Array


def gripper_init(n_joints: int, n_steps: int, dtype) -> GripperState:
    zeros = jnp.zeros(n_joints, dtype)
    zero = jnp.zeros((), dtype)
    return GripperState(
        count=jnp.zeros((), jnp.int32),
        alarm_step=jnp.asarray(n_steps, jnp.int32),
        peak=zero,
        r_sum=jnp.zeros(2, dtype),
        rr=zero,
        a00=zeros,
        a01=zeros,
        a11=zeros,
        b0=zeros,
        b1=zeros,
    )


def gripper_update(settings: DiagnosisSettings, hold, state: GripperState, r, jac, n, n_steps: int) -> GripperState:
    """One sample of the gripper residual ``r (2,)`` m with the tip Jacobian ``jac (2, J)`` m/rad
    at the FDI structure's angles, sample ``n``."""
    size = jnp.sqrt(r[0] * r[0] + r[1] * r[1])
    count = jnp.where(size > settings.gripper_threshold, state.count + 1, 0)
    alarm_step = jnp.where((count >= hold) & (state.alarm_step == n_steps), n, state.alarm_step)
    tau = (n - alarm_step).astype(r.dtype)
    inside = (n >= alarm_step) & (tau < settings.window)
    w = jnp.where(inside, 1.0, 0.0).astype(r.dtype)
    norm2 = jac[0] * jac[0] + jac[1] * jac[1]
    dot = jac[0] * r[0] + jac[1] * r[1]
    return GripperState(
        count=count,
        alarm_step=alarm_step,
        peak=jnp.maximum(state.peak, size),
        r_sum=state.r_sum + w * r,
        rr=state.rr + w * (r[0] * r[0] + r[1] * r[1]),
        a00=state.a00 + w * norm2,
        a01=state.a01 + w * norm2 * tau,
        a11=state.a11 + w * norm2 * tau * tau,
        b0=state.b0 + w * dot,
        b1=state.b1 + w * dot * tau,
    )


def fit_residuals(settings: DiagnosisSettings, state: GripperState):
    """The window's least-squares fits: ``(per joint residual sums of squares (J,), whether each
    joint's fit grows (J,), the gripper bias fit's residual sum of squares ())``.

    The growth of joint ``j``'s fit ``r_g = J_j (d_0 + d_1 tau)`` is ``d_1 W / d_0`` (``W`` the
    window): a drifting encoder's ``r_g`` has grown from zero just before the alarm, so it keeps
    growing at a comparable rate (``d_1 W / d_0`` of order ``W / tau_0`` with ``tau_0`` the
    samples since the drift started); a constant offset that happens to lie along ``J_j`` has
    ``d_1`` of zero."""
    det = state.a00 * state.a11 - state.a01 * state.a01
    ok = det > 0
    safe = jnp.where(ok, det, 1.0)
    d0 = (state.a11 * state.b0 - state.a01 * state.b1) / safe
    d1 = (state.a00 * state.b1 - state.a01 * state.b0) / safe
    joint = jnp.where(ok, state.rr - (d0 * state.b0 + d1 * state.b1), state.rr)
    count = settings.window.astype(state.rr.dtype)
    # d_1 W >= MIN_GROWTH d_0 with the same sign (a pure ramp from zero, d_0 = 0, grows too)
    slope = d1 * count
    growing = ok & (d1 != 0) & (d0 * slope >= -1e-6 * slope * slope) & (jnp.abs(slope) >= MIN_GROWTH * jnp.abs(d0))
    gripper = state.rr - (state.r_sum[0] * state.r_sum[0] + state.r_sum[1] * state.r_sum[1]) / count
    return joint, growing, gripper


# samples after a second x_c1 alarm in which an r_g alarm makes the alarms one encoder's step on
# a coupled arm (there the r_g alarm came within 2 samples of the x_c1 alarms)
COUPLED_GRACE = 10


MIN_GROWTH = 0.2  # the smallest growth d_1 W / d_0 of a drifting encoder's fit (W / tau_0 >= 0.4 for the slowest drift sampled)


def diagnose(settings: DiagnosisSettings, alarm_step, gripper: GripperState | None, n_steps: int):
    """The diagnosis code (``class_names``) and the sample it is taken at (``n_steps``: never)
    of one scenario, from its ``x_c1`` alarm steps ``alarm_step (J,)`` and its gripper state
    (``None`` when the gripper is not used)."""
    n_joints = alarm_step.shape[-1]
    complete = all(measured_joints(settings, n_joints))  # static: every encoder used
    never = jnp.asarray(n_steps, jnp.int32)
    amb, multi = code_of("ambiguous", n_joints), code_of("multiple", n_joints)
    first = jnp.argmin(alarm_step)
    ta = alarm_step[first]
    if gripper is None:
        g = never
        x_done = ta
    else:
        g = gripper.alarm_step
        with_g = g <= ta + settings.wait
        x_done = jnp.where(with_g, jnp.maximum(ta, g), ta + settings.wait)
    x_done = jnp.where(ta < n_steps, x_done, never)
    fit_done = jnp.where(g < n_steps, g + settings.window - 1, never)  # past the horizon: undecided
    # the x_c1 branch: a second joint's alarm before its decision makes it multiple, at once
    # (with X_g, COUPLED_GRACE samples later, for an r_g alarm to come or not)
    second = jnp.min(jnp.where(jnp.arange(n_joints) == first, never, alarm_step))  # the second-earliest alarm
    several = (second <= x_done) & (second < n_steps)
    x_done = jnp.where(several, second if gripper is None else second + COUPLED_GRACE, x_done)
    if gripper is None:
        x_code = jnp.where(several, multi, amb)
    else:
        # "x_c1 alone is the actuator" needs r_g sensitive to that joint's encoder: with an
        # encoder left out, r_g carries the model's open-loop error and its threshold is loose
        alone = 1 + first if complete else amb
        x_code = jnp.where(several, multi, jnp.where(with_g, 1 + n_joints + first, alone))
        # several x_c1 with r_g: one encoder's step on a coupled arm, told by r_g's direction
        # once its window is in (an actuator fault moves no r_g)
        coupled = several & (g <= second + COUPLED_GRACE)
        step_ss = gripper.rr - gripper.b0 * gripper.b0 / jnp.where(gripper.a00 > 0, gripper.a00, 1.0)
        order = jnp.argsort(step_ss)
        variance = step_ss[order[0]] / (2 * settings.window - 1).astype(step_ss.dtype)
        clear = step_ss[order[1]] - step_ss[order[0]] > settings.fit_margin * variance
        told = jnp.where(clear, 1 + n_joints + order[0], amb) if complete else jnp.asarray(amb)
        x_code = jnp.where(coupled, told, x_code)
        x_done = jnp.where(coupled, g + settings.window - 1, x_done)
    # the r_g branch: the best-fitting hypothesis, if clearly better than the runner-up
    if gripper is None:
        fit_code = jnp.asarray(amb)
    else:
        joint_ss, growing, grip_ss = fit_residuals(settings, gripper)
        # an encoder hypothesis needs a growing r_g: an offset along J_j is the gripper's
        ss = jnp.concatenate([jnp.where(growing, joint_ss, jnp.inf), grip_ss[None]])
        order = jnp.argsort(ss)
        best, runner_up = ss[order[0]], ss[order[1]]
        variance = best / (2 * settings.window - 2).astype(best.dtype)  # per number of the 2 W fitted, 2 parameters
        clear = runner_up - best > settings.fit_margin * variance
        # a joint whose encoder is not used: its actuator and its encoder look alike
        # with every encoder used; else r_g also carries the open-loop error of a joint out of
        # sight (its actuator and its encoder look alike, a block there looks like a drift of
        # a neighbour or, once stopped, like a gripper bias): no fit answer
        hyp = jnp.where(order[0] == n_joints, code_of("G", n_joints), 1 + n_joints + order[0])
        hyp = hyp if complete else jnp.asarray(amb)
        fit_code = jnp.where(clear, hyp, amb)
    use_fit = fit_done < x_done
    done = jnp.minimum(x_done, fit_done)
    code = jnp.where(done < n_steps, jnp.where(use_fit, fit_code, x_code), jnp.where((ta < n_steps) | (g < n_steps), amb, 0))
    # x_c1 alarms on a second joint later in the run revise the diagnosis to multiple
    later = (second < n_steps) & (second > done)
    return jnp.where(later, multi, code).astype(jnp.int32), jnp.where(later, second, done)


def true_class(actuator, encoder, gripper):
    """The class code (``class_names``) of one scenario's true faults: the single faulty
    component, ``none`` or ``multiple``, from the faulty actuators and encoders (J,) and the
    faulty gripper sensor () within the horizon (bools)."""
    n_joints = actuator.shape[-1]
    count = jnp.sum(actuator) + jnp.sum(encoder) + gripper.astype(jnp.int32)
    single = jnp.where(jnp.any(actuator), 1 + jnp.argmax(actuator), jnp.where(jnp.any(encoder), 1 + n_joints + jnp.argmax(encoder), 2 * n_joints + 1))
    return jnp.where(count == 0, 0, jnp.where(count == 1, single, code_of("multiple", n_joints))).astype(jnp.int32)
