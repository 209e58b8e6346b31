"""The simulator's records: ``Scenario`` (one arm/observer pair with its fault), ``Trajectory``
(the recorded signals) and ``Metrics`` (the FDI outcome and the supervisor outcome of each
scenario), and ``check_faults``, the check of a scenario batch's fault model.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from jaxfdi._validation import as_float_array, check_range, numeric_array
from jaxfdi.core.detection import FdiOutcome
from jaxfdi.core.plant import JointModel
from jaxfdi.core.sensors import SensorFaults
from jaxfdi.dynamics import RigidArm
from jaxfdi.sim.supervisor import SupervisorOutcome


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
        """The leading batch axes: ``()`` for one scenario, ``(B,)`` for a batch of ``B``."""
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
        its ``angle``, ``jaxfdi.residuals.ResidualGenerator``).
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
class Metrics(SupervisorOutcome, FdiOutcome):
    """The outcome of each scenario: the fields of ``FdiOutcome`` (detection, isolation,
    blocking estimates, diagnosis) followed by those of ``SupervisorOutcome`` (final pose,
    nearest reachable point, re-plans, alarm), flat so that ``m.detected`` and
    ``m.final_tip_error`` sit side by side; each field's shape and unit are those of its
    class (docs/metrics.md lists them all).

    The fields are inherited, never copied: a field added to either class is a field of
    ``Metrics`` (dataclass fields come in reverse method-resolution order, hence
    ``SupervisorOutcome`` first among the bases for ``FdiOutcome``'s fields first).
    ``Metrics.combine`` builds one from the two parts; ``m.fdi`` and ``m.supervision`` give
    them back.
    """

    @classmethod
    def combine(cls, fdi: FdiOutcome, supervision: SupervisorOutcome) -> Metrics:
        """The ``Metrics`` of an ``FdiOutcome`` and a ``SupervisorOutcome`` (same batch shape)."""
        return cls(**{f.name: getattr(part, f.name) for part in (fdi, supervision) for f in dataclasses.fields(part)})

    @property
    def fdi(self) -> FdiOutcome:
        """The ``FdiOutcome`` fields."""
        return FdiOutcome(**{f.name: getattr(self, f.name) for f in dataclasses.fields(FdiOutcome)})

    @property
    def supervision(self) -> SupervisorOutcome:
        """The ``SupervisorOutcome`` fields."""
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


if [f.name for f in dataclasses.fields(Metrics)] != [f.name for part in (FdiOutcome, SupervisorOutcome) for f in dataclasses.fields(part)]:
    raise TypeError("Metrics must hold the fields of FdiOutcome, then those of SupervisorOutcome, each once (a field name in both?)")
