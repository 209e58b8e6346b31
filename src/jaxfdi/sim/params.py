"""The simulator's shared parameters: ``SimParams`` (sample time, controller, observer,
detector, diagnosis, residual generator), ``default_params`` and the one check of every number.

Each number's rules (range, unit, per joint, integer, a description) are written once, as the
``param`` metadata of its field in ``PIGains``, ``ObserverGains``, ``DetectorSettings`` and
``DiagnosisSettings``; ``param_rules`` reads them back by their flat names (``kp``, ...,
``fit_margin``), and ``check_params``, ``with_values``, the sweep's ``PARAM_FACTORS`` and the
table of docs/model.md ("Parameters and their ranges", ``param_table``) all derive from it.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
from numpy.typing import ArrayLike

from jaxfdi._validation import ParamRule, as_float_array, check_names, check_positive, check_positive_int, check_range, numeric_array, param_rules_of
from jaxfdi.core.control import PIGains
from jaxfdi.core.detection import DetectorSettings
from jaxfdi.core.diagnosis import DiagnosisSettings, output_names
from jaxfdi.core.observer import ObserverGains
from jaxfdi.core.plant import DEFAULT_DT, DEFAULT_GAIN, DEFAULT_TAU, JointModel, servo_zoh
from jaxfdi.dynamics import RigidArm, check_rigid, rigid_arm
from jaxfdi.residuals import ObserverSettings, ResidualGenerator, default_generator, detector_defaults, generator_class, generator_name, generator_of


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
      generator: the residual generator the detector acts on (``jaxfdi.residuals``, a
        registered ``ResidualGenerator``; default the paper's observer, ``ObserverSettings()``).
    """

    dt: jax.Array
    controller: PIGains
    observer: ObserverGains
    detector: DetectorSettings
    diagnosis: DiagnosisSettings = dataclasses.field(default_factory=DiagnosisSettings)
    generator: ResidualGenerator = dataclasses.field(default_factory=ObserverSettings)


def default_params(
    dt: float = DEFAULT_DT,
    *,
    tau: ArrayLike = DEFAULT_TAU,
    gain: ArrayLike = DEFAULT_GAIN,
    kp: ArrayLike = (30.0, 30.0, 30.0),
    ki: ArrayLike = (150.0, 150.0, 150.0),
    u_max: ArrayLike = (12.0, 12.0, 12.0),
    k_r: ArrayLike = (237.4, 199.4, 161.0),
    k_i: ArrayLike = (1366.4, 1159.8, 945.3),
    threshold: ArrayLike | None = None,
    hold: int = 5,
    smoothing: float = 0.0,
    effort_gain: ArrayLike | None = None,
    effort_pole: float = 0.98,
    drive_level: float = 1.0,
    model: str | RigidArm | None = None,
    outputs: str | tuple | list | None = None,
    gripper_threshold: float = 4e-3,
    window: int = 100,
    wait: int = 250,
    fit_margin: float = 25.0,
    virtual_time: float = 0.01,
    generator="observer",
) -> SimParams:
    """The default parameters; every argument can be overridden.

    Each number's unit, range and shape are those of ``param_rules()`` (docs/model.md,
    "Parameters and their ranges"; ``dt`` in s, ``tau`` in s and ``gain`` in rad/s per V, per
    joint); a per-joint value is (J,) or a scalar for every joint, and J is the length of the
    per-joint values given.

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
    or a ``RigidArm``; ``None`` (default): the generator's (its class's ``default_model``:
    ``"servo"`` but for the coupled arm's ``torque`` residual).

    ``outputs`` are the measured outputs the FDI structure uses: ``None`` (every encoder, fig.
    2) or names among ``theta1 ... thetaJ`` and ``gripper`` (fig. 6); the gripper residual's
    ``gripper_threshold`` (m; 4 mm covers the default sensor noise, 1 mm gripper and 0.2 mrad
    encoders, with ``hold``), the diagnosis ``window`` and ``wait`` (samples), ``fit_margin`` and
    the virtual encoders' ``virtual_time`` (s) are described in ``jaxfdi.core.diagnosis``.

    ``generator`` is the residual generator the detector acts on: a name of
    ``jaxfdi.residuals.generator_names()`` (``"observer"``, the paper's, by default) with its
    default settings, or a settings object. ``threshold`` and ``effort_gain`` default to that
    generator's (its class's ``threshold`` and ``effort_gain``: calibrated like the observer's, for 2.5e-4 false
    alarms per noisy fault-free run)."""
    dt = check_positive("dt (sample time)", dt)
    gen_name = generator if isinstance(generator, str) else generator_name(generator)
    defaults = detector_defaults(gen_name)
    model = generator_class(gen_name).default_model if model is None else model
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
            virtual_time=np.float64(as_float_array("virtual_time", virtual_time, ())),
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


def check_outputs(name: str, outputs, n_joints: int) -> tuple | None:
    """The outputs setting: ``None`` or a non-empty set of names of ``output_names(J)``, as a
    tuple in that order (so equal sets compile once)."""
    return None if outputs is None else check_names(name, outputs, output_names(n_joints), "output")


def with_outputs(params: SimParams, outputs) -> SimParams:
    """``params`` whose FDI structure uses ``outputs`` (``DiagnosisSettings.outputs``, checked)."""
    outputs = check_outputs("outputs", outputs, np.shape(params.observer.k_r)[-1])
    return dataclasses.replace(params, diagnosis=dataclasses.replace(params.diagnosis, outputs=outputs))


def nominal_model(model: str | RigidArm, tau: ArrayLike, gain: ArrayLike, dt: float) -> JointModel | RigidArm:
    """The observer's nominal model named by ``default_params(model=...)``."""
    if isinstance(model, RigidArm):
        return check_rigid(model)
    if model == "servo":
        return servo_zoh(tau, gain, dt)
    if model == "rigid":
        return rigid_arm()
    raise ValueError(f"model must be 'servo', 'rigid' or a RigidArm, got {model!r}")


# the SimParams fields (groups) whose dataclass fields carry ``param`` rules
PARAM_CLASSES = dict(controller=PIGains, observer=ObserverGains, detector=DetectorSettings, diagnosis=DiagnosisSettings)


def collect_rules(classes: dict) -> dict[str, ParamRule]:
    """Flat name -> ``ParamRule`` (with its ``name`` and ``group``) of the ``param`` fields of
    ``classes`` (group -> dataclass), in group and field order; a flat name must be unique."""
    rules = {}
    for group, cls in classes.items():
        for name, rule in param_rules_of(cls).items():
            if name in rules:
                raise ValueError(f"parameter {name!r} of {group} is also in {rules[name].group}: flat names must be unique")
            rules[name] = dataclasses.replace(rule, name=name, group=group)
    return rules


RULES = collect_rules(PARAM_CLASSES)


def param_rules() -> dict[str, ParamRule]:
    """Every number of ``SimParams`` but ``dt`` by its flat name (as ``default_params`` and
    ``with_values`` name it: ``kp`` ... ``fit_margin``) -> its ``ParamRule``: range, unit, per
    joint ((J,)) or scalar (()), integer (int32 ``>= lo``), description, and the ``group``
    (``SimParams`` field: ``controller``, ``observer``, ``detector``, ``diagnosis``) that holds
    it. Read from the fields' ``param`` metadata; a fresh dict on each call."""
    return dict(RULES)


# the flat names of default_params -> the SimParams group that holds the field
PARAM_GROUPS = {name: rule.group for name, rule in RULES.items()}


def param_table() -> str:
    """The rules of ``param_rules`` as a markdown table (the one in docs/model.md,
    "Parameters and their ranges"): name, field, shape, allowed values with the unit, meaning."""
    lines = ["| name | field | shape | allowed values | meaning |", "| --- | --- | --- | --- | --- |"]
    for name, r in RULES.items():
        cells = (f"`{name}`", f"`{r.group}.{name}`", "(J,)" if r.per_joint else "()", r.allowed, r.doc)
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(lines)


def check_params(params: SimParams) -> None:
    """Every number of a concrete ``SimParams`` inside its range (``ValueError`` naming the
    field): the one check for ``default_params``, params files, sweeps, tuning and ``simulate``.
    The ranges, shapes and integer settings are those of ``param_rules``."""
    check_positive("params.dt (sample time)", as_float_array("params.dt", params.dt, ()))
    n = np.shape(params.observer.k_r)[-1:] or (1,)
    for name, rule in RULES.items():
        rule.check(rule.where, getattr(getattr(params, rule.group), name), n[0])
    check_outputs("params.diagnosis.outputs", params.diagnosis.outputs, n[0])
    model = params.observer.model
    generator_of(params.generator).check(
        model, n[0], params.dt, params.diagnosis.outputs is None or all(f"theta{j + 1}" in params.diagnosis.outputs for j in range(n[0]))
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


def with_values(params: SimParams, **values) -> SimParams:
    """``params`` with fields named as ``default_params`` names them (``param_rules``)
    replaced, then checked (concrete: per-joint values broadcast to (J,) float64, integer
    settings an int32 ()); the rest is kept."""
    unknown = sorted(set(values) - set(RULES))
    if unknown:
        raise ValueError(f"unknown parameter {unknown[0]!r}; known: {', '.join(RULES)}")
    groups = {}
    for name, v in values.items():
        rule = RULES[name]
        old = np.shape(getattr(getattr(params, rule.group), name))
        new = np.int32(v) if rule.integer else np.broadcast_to(as_float_array(name, v), old).copy()
        groups.setdefault(rule.group, {})[name] = new
    out = dataclasses.replace(params, **{g: dataclasses.replace(getattr(params, g), **kv) for g, kv in groups.items()})
    check_params(out)
    return out
