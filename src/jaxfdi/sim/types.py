"""The simulator's data: ``SimParams`` (sample time, controller, observer, detector),
``Scenario`` (one arm/observer pair with its fault), ``Trajectory`` (recorded signals) and
``Metrics`` (the FDI outcome and the supervisor outcome of each scenario).
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from jaxfdi._validation import as_float_array, check_names, check_positive, check_positive_int, check_range, numeric_array
from jaxfdi.core.control import PIGains
from jaxfdi.core.detection import DetectorSettings, FdiOutcome
from jaxfdi.core.diagnosis import DiagnosisSettings, output_names
from jaxfdi.core.observer import ObserverGains
from jaxfdi.core.plant import DEFAULT_DT, DEFAULT_GAIN, DEFAULT_TAU, JointModel, servo_zoh
from jaxfdi.core.sensors import SensorFaults
from jaxfdi.dynamics import RigidArm, check_rigid, rigid_arm
from jaxfdi.residuals import ImmSettings, KalmanSettings, MomentumSettings, ParitySettings
from jaxfdi.sim.generators import GENERATOR_DETECTORS, check_generator, check_generator_name, default_generator, generator_name
from jaxfdi.sim.supervisor import SupervisorOutcome


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SimParams:
    """Everything shared by the scenarios of a batch: sample time, controller, observer, detector.

    Attributes:
      dt: () sample time ``Ts`` in s (the plant and model matrices are discretised with it).
      controller: the real PI controller of eq. 2.
      observer: the FDI structure of fig. 2 (gains ``K_R``, ``K_I`` and the nominal model).
      detector: alarm thresholds.
      diagnosis: the outputs the FDI structure uses (fig. 2: the encoders; fig. 6: with the
        gripper position) and the diagnosis logic.
      generator: the residual generator the detector acts on (``jaxfdi.sim.generators``):
        ``None`` for the paper's observer (``observer``), or the settings of another one.
    """

    dt: jax.Array
    controller: PIGains
    observer: ObserverGains
    detector: DetectorSettings
    diagnosis: DiagnosisSettings = dataclasses.field(default_factory=DiagnosisSettings)
    generator: MomentumSettings | KalmanSettings | ImmSettings | ParitySettings | None = None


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
    threshold=None,
    hold: int = 5,
    smoothing: float = 0.0,
    effort_gain=None,
    effort_pole: float = 0.98,
    drive_level: float = 1.0,
    model: str | RigidArm = "servo",
    outputs=None,
    gripper_threshold: float = 4e-3,
    window: int = 100,
    wait: int = 250,
    fit_margin: float = 25.0,
    generator="observer",
) -> SimParams:
    """The default parameters; every argument can be overridden.

    The nominal DC servos (``tau``, ``gain``), the PI controller of eq. 2, and an FDI
    structure that obeys the paper's rules (section 2): its loop is asymptotically stable and
    faster than the plant's PI loop on every joint (spectral radius 0.99414 / 0.99407 /
    0.99401 against 0.99421 / 0.99430 / 0.99443). ``K_R``, ``K_I`` are gradient-tuned
    (``jaxfdi.tuning``); the adaptive-threshold gain ``a = 0.15`` covers the 5 % plant
    mismatch (``x_c1 ~ (dK/K - dtau/tau) u``, at most 0.1 ``|u|``) with a margin for the
    observer's transients; ``h`` is calibrated for 2.5e-4 false alarms per noisy fault-free
    run, re-plan speeds included (``experiments/default_params.py`` reproduces it).

    ``model`` is the observer's nominal model: ``"servo"`` (the paper's decoupled servos from
    ``tau``, ``gain``), ``"rigid"`` (the nominal coupled arm, ``jaxfdi.dynamics.rigid_arm()``)
    or a ``RigidArm``.

    ``outputs`` are the measured outputs the FDI structure uses: ``None`` (every encoder, fig.
    2) or names among ``theta1 ... thetaJ`` and ``gripper`` (fig. 6); the gripper residual's
    ``gripper_threshold`` (m; 4 mm covers the default sensor noise, 1 mm gripper and 0.2 mrad
    encoders, with ``hold``), the diagnosis ``window`` and ``wait`` (samples) and ``fit_margin``
    are described in ``jaxfdi.core.diagnosis``.

    ``generator`` is the residual generator the detector acts on: a name of
    ``jaxfdi.sim.generators.GENERATORS`` (``"observer"``, the paper's, by default) with its
    default settings, or a settings object. ``threshold`` and ``effort_gain`` default to that
    generator's (``GENERATOR_DETECTORS``: calibrated like the observer's, for 2.5e-4 false
    alarms per noisy fault-free run)."""
    dt = check_positive("dt (sample time)", dt)
    gen_name = check_generator_name(generator) if isinstance(generator, str) else generator_name(generator)
    defaults = GENERATOR_DETECTORS[gen_name]
    threshold = defaults["threshold"] if threshold is None else threshold
    effort_gain = defaults["effort_gain"] if effort_gain is None else effort_gain
    per_joint = dict(tau=tau, gain=gain, kp=kp, ki=ki, u_max=u_max, k_r=k_r, k_i=k_i, threshold=threshold, effort_gain=effort_gain)
    sizes = {k: np.size(v) for k, v in per_joint.items() if np.ndim(v) > 0}
    n = max(sizes.values(), default=1)  # a scalar is the same value on every joint
    for name, size in sizes.items():
        if size != n:
            raise ValueError(f"{name} has {size} entries but other per-joint values have {n}: give {n} (one per joint) or a scalar")
    vec = {k: as_float_array(k, np.broadcast_to(numeric_array(k, v), (n,))) for k, v in per_joint.items()}
    check_range("tau", vec["tau"], 0.0, None, lo_open=True, unit="s")
    params = SimParams(
        dt=np.float64(dt),
        controller=PIGains(kp=vec["kp"], ki=vec["ki"], u_max=vec["u_max"]),
        observer=ObserverGains(k_r=vec["k_r"], k_i=vec["k_i"], model=nominal_model(model, vec["tau"], vec["gain"], dt)),
        detector=DetectorSettings(
            threshold=vec["threshold"],
            hold=np.int32(check_positive_int("hold (consecutive samples)", hold)),
            smoothing=np.float64(as_float_array("smoothing", smoothing, ())),
            effort_gain=vec["effort_gain"],
            effort_pole=np.float64(as_float_array("effort_pole", effort_pole, ())),
            drive_level=np.float64(as_float_array("drive_level", drive_level, ())),
        ),
        diagnosis=DiagnosisSettings(
            gripper_threshold=np.float64(as_float_array("gripper_threshold", gripper_threshold, ())),
            window=np.int32(check_positive_int("window (samples)", window)),
            wait=np.int32(check_count("wait (samples)", wait)),
            fit_margin=np.float64(as_float_array("fit_margin", fit_margin, ())),
            outputs=check_outputs("outputs", outputs, n),
        ),
        generator=default_generator(gen_name, n) if isinstance(generator, str) else generator,
    )
    check_params(params)
    return params


def check_count(name: str, value) -> int:
    """An integer >= 0."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ValueError(f"{name} must be an integer >= 0, got {value!r}")
    return int(value)


def check_outputs(name: str, outputs, n_joints: int):
    """The outputs setting: ``None`` or a non-empty set of names of ``output_names(J)``, as a
    tuple in that order (so equal sets compile once)."""
    return None if outputs is None else check_names(name, outputs, output_names(n_joints), "output")


def with_outputs(params: SimParams, outputs) -> SimParams:
    """``params`` whose FDI structure uses ``outputs`` (``DiagnosisSettings.outputs``, checked)."""
    outputs = check_outputs("outputs", outputs, np.shape(params.observer.k_r)[-1])
    return dataclasses.replace(params, diagnosis=dataclasses.replace(params.diagnosis, outputs=outputs))


def nominal_model(model, tau, gain, dt):
    """The observer's nominal model named by ``default_params(model=...)``."""
    if isinstance(model, RigidArm):
        return check_rigid(model)
    if model == "servo":
        return servo_zoh(tau, gain, dt)
    if model == "rigid":
        return rigid_arm()
    raise ValueError(f"model must be 'servo', 'rigid' or a RigidArm, got {model!r}")


# name, lower bound, open at the lower bound, upper bound (open), unit; every SimParams number
PARAM_RANGES = dict(
    kp=(0.0, True, None, "V/rad"),
    ki=(0.0, False, None, "V/(rad s)"),
    u_max=(0.0, True, None, "V"),
    k_r=(0.0, True, None, "V/rad"),
    k_i=(0.0, False, None, "V/(rad s)"),
    threshold=(0.0, True, None, "V"),
    smoothing=(0.0, False, 1.0, ""),
    effort_gain=(0.0, False, 1.0, "V per V of command"),
    effort_pole=(0.0, False, 1.0, ""),
    drive_level=(0.0, True, None, "V"),
    gripper_threshold=(0.0, True, None, "m"),
    fit_margin=(0.0, True, None, "residual variances"),
)

# integer settings: name -> smallest value
PARAM_COUNTS = dict(hold=1, window=2, wait=0)


def check_params(params: SimParams) -> None:
    """Every number of a concrete ``SimParams`` inside its range (``ValueError`` naming the
    field): the one check for ``default_params``, params files, sweeps, tuning and ``simulate``."""
    check_positive("params.dt (sample time)", as_float_array("params.dt", params.dt, ()))
    n = np.shape(params.observer.k_r)[-1:] or (1,)
    for name, (lo, lo_open, hi, unit) in PARAM_RANGES.items():
        group = getattr(params, PARAM_GROUPS[name])
        value = as_float_array(f"params.{PARAM_GROUPS[name]}.{name}", getattr(group, name))
        if name in ("kp", "ki", "u_max", "k_r", "k_i", "threshold", "effort_gain") and value.shape != n:
            raise ValueError(f"params.{PARAM_GROUPS[name]}.{name} must have shape {n} (one per joint), got {value.shape}")
        check_range(f"params.{PARAM_GROUPS[name]}.{name}", value, lo, hi, lo_open=lo_open, hi_open=hi is not None, unit=unit)
    for name, least in PARAM_COUNTS.items():
        where = f"params.{PARAM_GROUPS[name]}.{name}"
        value = numeric_array(where, getattr(getattr(params, PARAM_GROUPS[name]), name))
        if value.shape != () or value.dtype.kind not in "iu" or int(value) < least:
            raise ValueError(f"{where} must be an integer >= {least} (samples), got {value!r}")
    check_outputs("params.diagnosis.outputs", params.diagnosis.outputs, n[0])
    model = params.observer.model
    check_generator(
        params.generator, model, n[0], params.dt, params.diagnosis.outputs is None or all(f"theta{j + 1}" in params.diagnosis.outputs for j in range(n[0]))
    )
    if isinstance(model, RigidArm):
        try:
            check_rigid(model)
        except ValueError as exc:
            raise ValueError(f"params.observer.model: {exc}") from exc
    elif isinstance(model, JointModel):
        as_float_array("params.observer.model.a", model.a)
        as_float_array("params.observer.model.b", model.b)
    else:
        raise ValueError(f"params.observer.model must be a JointModel (decoupled servos) or a RigidArm (nominal coupled arm), got {type(model).__name__}")


# the flat names of default_params -> the SimParams group that holds the field
PARAM_GROUPS = dict(
    kp="controller",
    ki="controller",
    u_max="controller",
    k_r="observer",
    k_i="observer",
    threshold="detector",
    hold="detector",
    smoothing="detector",
    effort_gain="detector",
    effort_pole="detector",
    drive_level="detector",
    gripper_threshold="diagnosis",
    window="diagnosis",
    wait="diagnosis",
    fit_margin="diagnosis",
)


def with_values(params: SimParams, **values) -> SimParams:
    """``params`` with fields named as ``default_params`` names them replaced (concrete:
    per-joint values broadcast to (J,) float64, ``hold`` an int32); the rest is kept."""
    unknown = sorted(set(values) - set(PARAM_GROUPS))
    if unknown:
        raise ValueError(f"unknown parameter {unknown[0]!r}; known: {', '.join(PARAM_GROUPS)}")
    groups = {}
    for name, v in values.items():
        group = getattr(params, PARAM_GROUPS[name])
        old = np.shape(getattr(group, name))
        new = np.int32(v) if name in PARAM_COUNTS else np.broadcast_to(as_float_array(name, v), old).copy()
        groups.setdefault(PARAM_GROUPS[name], {})[name] = new
    out = dataclasses.replace(params, **{g: dataclasses.replace(getattr(params, g), **kv) for g, kv in groups.items()})
    check_params(out)
    return out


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
      stagger: (J,) s after ``onset`` at which each joint's actuator fault starts (0: all at once).
      clear: (J,) s at which each joint's fault clears (``inf``: never; a jam that comes and goes).
      ramp: (J,) s over which an incipient fault's ``k`` grows from 0 to its value (0: abrupt).
      mix: () bool, the reading of a partial fault (0 < k < 1): False the *sticking* model
        (the joint moves ``1 - k`` of each step), True eq. 10's *mix* (the actuator runs, the
        joint shows ``(1 - k) theta + k theta_0``). A full block is the same in both.
      sensor: the sensor faults (``SensorFaults``: encoder bias, stuck, drift; gripper bias).
      plant: the real joints: a ``JointModel`` (decoupled servos, discretised at
        ``SimParams.dt``) or a ``RigidArm`` (the coupled arm, leaves (J,) and gravity ());
        differs from the FDI model by the plant mismatch.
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
    plant: JointModel | RigidArm
    encoder_noise: jax.Array
    gripper_noise: jax.Array
    seed: jax.Array
    stagger: jax.Array
    clear: jax.Array
    ramp: jax.Array
    mix: jax.Array
    sensor: SensorFaults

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
      theta_model: (B, N, J) model angles ``y_m`` in rad (another generator's angle estimate,
        ``jaxfdi.sim.generators.generator_angle``).
      u: (B, N, J) controller commands in V.
      x_c1: (B, N, J) corrective control in V (another generator's residual, in its unit,
        when ``SimParams.generator`` is set).
      stat: (B, N, J) detection statistic ``s`` in V.
      alarm: (B, N, J) joint in alarm.
      tip: (B, N, 2) true tip position in m.
      gripper: (B, N, 2) measured gripper position ``X_g`` in m (noise and sensor faults included).
      gripper_residual: (B, N, 2) kinematic parity ``r_g = X_g - T(y)`` in m, with the FDI
        structure's angles (the model's on joints whose encoder it does not use).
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
    gripper_residual: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Metrics:
    """The outcome of each scenario: the fields of ``FdiOutcome`` (detection, isolation,
    blocking estimates) followed by those of ``SupervisorOutcome`` (final pose, nearest
    reachable point, re-plans, alarm), flat so that ``m.detected`` and ``m.final_tip_error``
    sit side by side. ``m.fdi`` and ``m.supervision`` give the two parts.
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

    @classmethod
    def combine(cls, fdi: FdiOutcome, supervision: SupervisorOutcome) -> Metrics:
        return cls(**{f.name: getattr(part, f.name) for part in (fdi, supervision) for f in dataclasses.fields(part)})

    @property
    def fdi(self) -> FdiOutcome:
        return FdiOutcome(**{f.name: getattr(self, f.name) for f in dataclasses.fields(FdiOutcome)})

    @property
    def supervision(self) -> SupervisorOutcome:
        return SupervisorOutcome(**{f.name: getattr(self, f.name) for f in dataclasses.fields(SupervisorOutcome)})


def check_faults(scenario: Scenario, batch: tuple, n_joints: int) -> None:
    """The fault model of a concrete scenario batch: shapes and ranges (``ValueError`` naming
    the field): ``stagger >= 0``, a finite ``clear`` after the joint's start, ``ramp >= 0``,
    ``mix`` bool, and sensor faults that are finite numbers with onsets >= 0."""
    j = batch + (n_joints,)
    sf = scenario.sensor
    if not isinstance(sf, SensorFaults):
        raise ValueError(f"scenario.sensor must be a SensorFaults, got {type(sf).__name__}")
    fields = dict(stagger=(scenario.stagger, j), clear=(scenario.clear, j), ramp=(scenario.ramp, j), mix=(scenario.mix, batch))
    fields |= {
        f"sensor.{k}": (getattr(sf, k), shape)
        for k, shape in (("onset", j), ("bias", j), ("drift", j), ("stuck", j), ("gripper_onset", batch), ("gripper_bias", batch + (2,)))
    }
    for name, (value, shape) in fields.items():
        if np.shape(value) != shape:
            raise ValueError(f"scenario.{name} has shape {np.shape(value)}; expected {shape}")
    for name in ("mix", "sensor.stuck"):
        if numeric_array(f"scenario.{name}", fields[name][0]).dtype != np.bool_:
            raise ValueError(f"scenario.{name} must be booleans")
    check_range("scenario.stagger", as_float_array("scenario.stagger", scenario.stagger), 0.0, None, unit="s")
    check_range("scenario.ramp", as_float_array("scenario.ramp", scenario.ramp), 0.0, None, unit="s")
    for name in ("sensor.bias", "sensor.drift", "sensor.gripper_bias"):
        as_float_array(f"scenario.{name}", fields[name][0])  # finite numbers (no NaN)
    for name in ("sensor.onset", "sensor.gripper_onset"):
        onset = numeric_array(f"scenario.{name}", fields[name][0]).astype(np.float64)
        if np.any(np.isnan(onset)) or np.any(onset < 0):
            raise ValueError(f"scenario.{name} must be >= 0 s (inf for a healthy sensor), not NaN")
    clear = numeric_array("scenario.clear", scenario.clear).astype(np.float64)
    start = np.asarray(scenario.onset, np.float64)[..., None] + np.asarray(scenario.stagger, np.float64)
    bad = np.isnan(clear) | (np.isfinite(clear) & ~(clear > start))
    if np.any(bad):
        i = np.argwhere(bad)[0]
        raise ValueError(
            f"scenario.clear must come after the fault's start (onset + stagger) or be inf (never clears): joint {i[-1] + 1} clears at {clear[tuple(i)]} s but starts at {start[tuple(i)]} s"
        )
