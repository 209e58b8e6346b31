"""Detection and isolation on the corrective control ``x_c1`` (the FDI outcome of a run).

Per joint statistic ``s = r - a e``: the residual ``r = |x_c1|`` (optionally smoothed) less
``a`` times the low-passed command magnitude ``e`` (``e_n = lambda e_{n-1} + (1 - lambda)
|u_n|``): the adaptive threshold ``h + a e`` of robust FDI, since a healthy joint with a
relative mismatch ``delta`` has ``x_c1`` of about ``delta u``. A joint is in alarm once
``s > h`` for ``m`` consecutive samples (latched); the estimated blocking position is the
measured angle over the ``m`` confirming samples.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxfdi._validation import param


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DetectorSettings:
    """Thresholds of the alarm logic.

    Attributes:
      threshold: (J,) alarm level ``h`` on ``s`` in V.
      hold: () int, consecutive samples ``m`` above ``h`` needed for an alarm (>= 1).
      smoothing: () in [0, 1); ``r_n = smoothing r_{n-1} + (1 - smoothing) |x_c1,n|`` (0: raw).
      effort_gain: (J,) ``a`` in [0, 1), V of threshold per V of command (0: fixed threshold).
      effort_pole: () ``lambda`` in [0, 1) of the command low-pass (per sample).
      drive_level: () V; samples with ``|u| >= drive_level`` feed the estimate ``k_hat``.
    """

    threshold: jax.Array = param(lo=0.0, lo_open=True, unit="V", per_joint=True, doc="alarm threshold h")
    hold: jax.Array = param(lo=1, integer=True, unit="samples", doc="consecutive samples above h")
    smoothing: jax.Array = param(lo=0.0, hi=1.0, doc="statistic smoothing")
    effort_gain: jax.Array = param(lo=0.0, hi=1.0, unit="V per V of command", per_joint=True, doc="adaptive threshold gain a")
    effort_pole: jax.Array = param(lo=0.0, hi=1.0, doc="pole of the command low-pass of the adaptive threshold")
    drive_level: jax.Array = param(lo=0.0, lo_open=True, unit="V", doc="drive level for k_hat")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DetectorState:
    """Streaming state of the alarm logic for one scenario (all (J,)).

    ``residual`` is ``r``, ``effort`` the low-passed ``|u|``, ``stat`` ``s = r - a e``;
    ``alarm_step`` is the sample index of each joint's first alarm, ``n_steps`` if none;
    ``y_sum`` the sum of the measured angles over the current run of samples above ``h``.
    """

    residual: jax.Array
    effort: jax.Array
    stat: jax.Array
    count: jax.Array
    alarm_step: jax.Array
    theta0_hat: jax.Array
    y_sum: jax.Array


def detector_init(n_joints: int, n_steps: int, dtype) -> DetectorState:
    return DetectorState(
        residual=jnp.zeros(n_joints, dtype),
        effort=jnp.zeros(n_joints, dtype),
        stat=jnp.zeros(n_joints, dtype),
        count=jnp.zeros(n_joints, jnp.int32),
        alarm_step=jnp.full(n_joints, n_steps, jnp.int32),
        theta0_hat=jnp.full(n_joints, jnp.nan, dtype),
        y_sum=jnp.zeros(n_joints, dtype),
    )


def detector_update(settings: DetectorSettings, state: DetectorState, x_c1, u, y, n, n_steps: int, margin=None) -> DetectorState:
    """One sample of the alarm logic on ``x_c1 (J,)`` with commands ``u (J,)`` and measured
    angles ``y (J,)`` at sample ``n``; ``margin (J,)`` (optional, the residual's unit) is a
    state-dependent part of the threshold the residual generator computed."""
    residual = settings.smoothing * state.residual + (1 - settings.smoothing) * jnp.abs(x_c1)
    effort = settings.effort_pole * state.effort + (1 - settings.effort_pole) * jnp.abs(u)
    stat = residual - settings.effort_gain * effort
    if margin is not None:
        stat = stat - margin
    over = stat > settings.threshold
    count = jnp.where(over, state.count + 1, 0)
    y_sum = jnp.where(over, state.y_sum + y, 0.0)
    newly = (count >= settings.hold) & (state.alarm_step == n_steps)
    return DetectorState(
        residual=residual,
        effort=effort,
        stat=stat,
        count=count,
        alarm_step=jnp.where(newly, n, state.alarm_step),
        # the m confirming samples all see the blocked joint: their mean divides the
        # encoder noise by sqrt(m)
        theta0_hat=jnp.where(newly, y_sum / jnp.maximum(count, 1), state.theta0_hat),
        y_sum=y_sum,
    )


def excitation(settings: DetectorSettings, signature) -> jax.Array:
    """Faulty joints whose fault a noise-free detector would see: signature peak (J,) in V
    above ``h`` (see ``Metrics.excited``)."""
    return signature > settings.threshold


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class FdiOutcome:
    """What the FDI structure concluded in each scenario (leading batch axis ``B`` when
    batched). Times in s (``inf``: never), angles in rad, ``nan`` where a value does not apply.

    Attributes:
      faulty: (B,) any joint with ``k > 0`` whose onset falls inside the horizon.
      excited: (B, J) the fault of this faulty joint is visible to the FDI structure: its
        signature (``signature_peak``) crosses ``h``, so a noise-free detector would see it.
      undetectable: (B,) faulty, and on every faulty joint the signature stays below ``h``
        by more than the noise part of ``x_c1`` ever reached (``signature_peak + noise_peak
        < h``): no alarm on a faulty joint is possible (exact for ``smoothing = 0``). A joint
        blocked at rest and never commanded to move is undetectable.
      marginal: (B,) faulty, neither excited nor undetectable: the signature came within the
        noise of ``h``; whether it is detected is a matter of chance.
      alarm: (B, J) joint in alarm at the end (the isolated set).
      alarm_time: (B, J) time of each joint's first alarm.
      detected: (B,) faulty and an alarm at or after onset.
      detection_time: (B,) first alarm at or after onset.
      detection_delay: (B,) ``detection_time - onset`` (onset = first sample at or after ``t_f``).
      isolation_correct: (B,) detected, every excited faulty joint in alarm and no healthy one.
      isolation_delay: (B,) time from onset until the last alarmed (faulty) joint alarmed,
        where isolation is correct.
      false_alarm: (B,) an alarm before onset or on a healthy joint.
      missed: (B,) an excited fault that raised no alarm.
      theta0_true: (B, J) true blocking positions (nan on healthy joints).
      theta0_hat: (B, J) measured angle at each joint's alarm, mean over the ``m`` confirming
        samples (nan where no alarm).
      k_hat: (B, J) least-squares ``-x_c1 / u`` over driven samples after onset: eq. 9's
        estimate of ``k``, unbiased for the *mix* reading of a partial fault (eq. 10).
      k_hat_sticking: (B, J) ``k`` of the *sticking* reading (the joint moves ``1 - k`` of
        each step), identified from the encoder increments and commands over the same samples
        (``sticking_estimate``); nan unless the batch has partial faults and the FDI model is
        the 2-state servo.
      peak_healthy_stat: (B, J) largest ``s`` while the joint was healthy (margin to ``h``).
      signature_peak: (B, J) the fault's signature: the largest statistic of a noise-free
        twin of the observer (same commands, true joint angles) on the faulty joint after
        onset, V (-inf on healthy joints).
      noise_peak: (B, J) the largest noise part ``|x_c1 - x_c1 of the twin|`` on the faulty
        joint after onset, V (0 on healthy joints).
      diagnosis: (B,) int, the class the diagnosis logic concluded (``jaxfdi.core.diagnosis``).
      diagnosis_time: (B,) when it was concluded, s (inf: no fault seen).
      true_class: (B,) int, the class of the true faults.
      diagnosis_correct: (B,) ``diagnosis == true_class``.
      gripper_peak: (B,) largest ``|r_g|`` of the run, m (nan when the gripper is not used).

    A joint is faulty from its actuator fault's start or its encoder fault's onset, whichever
    comes first; the fields above use that start. A gripper-sensor fault moves no ``x_c1``:
    only the diagnosis sees it.
    """

    faulty: jax.Array
    excited: jax.Array
    undetectable: jax.Array
    marginal: jax.Array
    alarm: jax.Array
    alarm_time: jax.Array
    detected: jax.Array
    detection_time: jax.Array
    detection_delay: jax.Array
    isolation_correct: jax.Array
    isolation_delay: jax.Array
    false_alarm: jax.Array
    missed: jax.Array
    theta0_true: jax.Array
    theta0_hat: jax.Array
    k_hat: jax.Array
    k_hat_sticking: jax.Array
    peak_healthy_stat: jax.Array
    signature_peak: jax.Array
    noise_peak: jax.Array
    diagnosis: jax.Array
    diagnosis_time: jax.Array
    true_class: jax.Array
    diagnosis_correct: jax.Array
    gripper_peak: jax.Array


def sticking_estimate(sums, dtype):
    """``k`` (J,) of the sticking reading from its streamed least-squares sums (nan where
    there are none).

    A sticking joint of the 2-state servo ``(theta, omega)`` moves ``d_n = c (a01 omega_n +
    b0 u_n)`` with ``omega_{n+1} = c (a11 omega_n + b1 u_n)``, ``c = 1 - k``. Eliminating the
    unmeasured velocity gives, exactly, ``d_n = c (b0 u_n + a11 d_{n-1}) + c^2 (a01 b1 - a11
    b0) u_{n-1}``: linear least squares in ``(c, c^2)`` over the driven samples after onset,
    with the nominal model's coefficients. Encoder noise in ``d_{n-1}`` biases it towards
    ``k = 1`` (errors in variables); noise-free it is exact up to the plant mismatch.
    """
    if sums is None:
        return None
    _, _, s11, s12, s22, r1, r2 = sums
    det = s11 * s22 - s12 * s12
    ok = det > 1e-12 * s11 * s22
    c = (s22 * r1 - s12 * r2) / jnp.where(ok, det, 1.0)
    return jnp.where(ok, 1.0 - c, jnp.nan).astype(dtype)


def summarize(
    *,
    faulty_joint,
    onset_step,
    settings: DetectorSettings,
    det: DetectorState,
    signature,
    noise_peak,
    theta_block,
    khat_num,
    khat_den,
    peak_healthy,
    dt,
    n_steps: int,
    first_fault_step=None,
    sticking=None,
    diagnosis=None,
    diagnosis_step=None,
    truth=None,
    gripper_peak=None,
) -> FdiOutcome:
    """Turns one scenario's streamed detector accumulators into its ``FdiOutcome`` (unbatched).

    ``faulty_joint (J,)`` the joints faulty within the horizon, ``onset_step (J,)`` the sample
    each one's fault starts (any value on healthy joints), ``first_fault_step`` () the first of
    those (default: their minimum); the diagnosis fields default to none (code 0)."""
    dtype = det.theta0_hat.dtype
    n_joints = onset_step.shape[-1]
    if first_fault_step is None:
        first_fault_step = jnp.min(jnp.where(faulty_joint, onset_step, n_steps))
    onset_time = first_fault_step.astype(dtype) * dt
    faulty = jnp.any(faulty_joint)
    alarm = det.alarm_step < n_steps
    inf = jnp.asarray(jnp.inf, dtype)
    alarm_time = jnp.where(alarm, det.alarm_step.astype(dtype) * dt, inf)
    after = alarm & (det.alarm_step >= first_fault_step)
    detection_time = jnp.min(jnp.where(after, alarm_time, inf))
    detected = faulty & jnp.any(after)
    excited = excitation(settings, signature) & faulty_joint
    # |x_c1| - a e <= (twin statistic) + |noise part|: below h everywhere, no alarm is possible
    undetectable = faulty & jnp.all(~faulty_joint | (signature + noise_peak < settings.threshold))
    # every excited faulty joint in alarm, no healthy one; a faulty joint that was never
    # excited may be isolated or not (nothing could reveal it)
    isolation_correct = detected & jnp.all(alarm <= faulty_joint) & jnp.all(excited <= alarm)
    # when isolation is correct the alarmed joints are all faulty and include every excited one
    last_isolated = jnp.max(jnp.where(alarm & faulty_joint, alarm_time, -inf))
    false_joint = alarm & ((~faulty_joint) | (det.alarm_step < onset_step))
    nan = jnp.asarray(jnp.nan, dtype)
    zero = jnp.zeros((), jnp.int32)
    diagnosis = zero if diagnosis is None else diagnosis
    truth = zero if truth is None else truth
    diagnosis_step = jnp.asarray(n_steps, jnp.int32) if diagnosis_step is None else diagnosis_step
    return FdiOutcome(
        faulty=faulty,
        excited=excited,
        undetectable=undetectable,
        marginal=faulty & ~jnp.any(excited) & ~undetectable,
        alarm=alarm,
        alarm_time=alarm_time,
        detected=detected,
        detection_time=detection_time,
        detection_delay=jnp.where(detected, detection_time - onset_time, nan),
        isolation_correct=isolation_correct,
        isolation_delay=jnp.where(isolation_correct, last_isolated - onset_time, nan),
        false_alarm=jnp.any(false_joint),
        missed=jnp.any(excited) & ~detected,
        theta0_true=jnp.where(faulty_joint, theta_block, nan),
        theta0_hat=det.theta0_hat,
        k_hat=jnp.where(khat_den > 0, khat_num / jnp.where(khat_den > 0, khat_den, 1), nan),
        k_hat_sticking=jnp.full(n_joints, nan) if sticking is None else sticking_estimate(sticking, dtype),
        peak_healthy_stat=peak_healthy,
        signature_peak=signature,
        noise_peak=noise_peak,
        diagnosis=diagnosis,
        diagnosis_time=jnp.where(diagnosis_step < n_steps, diagnosis_step.astype(dtype) * dt, inf),
        true_class=truth,
        diagnosis_correct=diagnosis == truth,
        gripper_peak=nan if gripper_peak is None else jnp.asarray(gripper_peak, dtype),
    )
