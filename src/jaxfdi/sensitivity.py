"""The sensitivity-matrix method (paper, section 5): which measured outputs reveal which faults.

The fault parameters of a scenario, for an arm with ``J`` joints (``fault_names``):

* ``A1 .. AJ``: the actuator fault level ``k_i`` (``Scenario.fault``, dimensionless; the
  sticking plant ``x_{n+1} = (1 - k) free_step + k (theta_n, 0)``);
* ``E1 .. EJ``: the encoder biases ``b_i`` in rad (``SensorFaults.bias``);
* ``Gx, Gy``: the gripper-sensor bias in m (``SensorFaults.gripper_bias``).

``sensitivity_matrix`` differentiates the recorded signals of a noise-free run with respect to
all of them at once, by forward-mode autodiff through the simulator (``jax.jvp`` on a batch of
unit tangents, one per parameter), batched over scenarios. It gives, per sample, the
derivatives of the **measured outputs** (the readings ``y_i`` of the chosen encoders, ``X_g``)
and of the **residuals** the FDI structure computes from them (``x_c1,i`` on each chosen
encoder, the gripper parity ``r_g = X_g - T(y)`` with ``X_g``, see ``jaxfdi.core.diagnosis``).

From it:

* ``signature_matrix``: the fault signature matrix, residual rows by fault columns: the RMS
  of each sensitivity over a window, each residual in units of its alarm threshold, each
  fault column divided by its largest entry, thresholded (``tol``);
* ``isolability`` / ``ambiguous_pairs`` / ``undetectable``: the structural result, a pair of
  faults is distinguishable when both are detectable and their signature columns differ;
* ``isolability_index``: the smallest angle between two fault directions (the residual
  sensitivities stacked over the window and the scenarios, threshold-scaled) and the
  condition number of the block, a quantitative margin beside the structural yes/no;
* ``select_outputs``: the smallest measured-output set whose signatures isolate a requested
  set of faults, ties broken by the largest index (exhaustive over the non-empty subsets);
* ``inverse_sensitivity``: least-squares estimates of the fault parameters from residual
  deviations over a window, to report beside the threshold logic.

With the encoders alone, an actuator and the encoder of the same joint both move only
``x_c1,i``: ambiguous, never mis-isolated. With ``X_g`` an encoder fault also moves ``r_g``
(along the Jacobian column ``J_i``) and an actuator fault does not (the encoders and the
gripper both see the real joint): every single actuator and encoder fault is isolable.

Sensitivities are taken around the given scenario with its noise off (the derivative of the
noise-free trajectory). For the decoupled servo model of the FDI structure every output set
is composed, exactly, from two runs (every encoder used, no encoder used): each joint's
observer depends only on its own encoder. A coupled observer model (``RigidArm``) runs the
simulator once per output set.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi._validation import as_float_array, check_names, check_range, numeric_array
from jaxfdi.core.arm import Arm, forward_kinematics, jacobian
from jaxfdi.core.diagnosis import GRIPPER, output_names
from jaxfdi.core.plant import JointModel
from jaxfdi.sim.loop import rollout
from jaxfdi.sim.run import batch_features, cast_floats, validate_inputs
from jaxfdi.sim.scenarios import make_scenarios
from jaxfdi.sim.types import Scenario, SimParams, Trajectory, check_outputs, default_params, with_outputs

DEFAULT_STEPS = 1500  # 1.5 s at the default 1 ms sample time: the move and the onset inside
DEFAULT_TOL = 1e-3  # signature threshold, relative to the column's largest entry

FAULT_UNITS = dict(A="", E="rad", G="m")


def fault_names(n_joints: int) -> tuple:
    """The fault parameters: actuators ``A1..AJ`` (k), encoder biases ``E1..EJ`` (rad),
    gripper biases ``Gx, Gy`` (m)."""
    return tuple(f"A{i + 1}" for i in range(n_joints)) + tuple(f"E{i + 1}" for i in range(n_joints)) + ("Gx", "Gy")


def fault_unit(name: str) -> str:
    """The unit of a fault parameter (``""`` for the actuator level ``k``)."""
    return FAULT_UNITS[name[0]]


def all_outputs(n_joints: int) -> tuple:
    """Every measurable output: the encoders and the gripper sensor."""
    return output_names(n_joints)


def residual_names(outputs: tuple, n_joints: int) -> tuple:
    """The residuals of an output set: ``x_c1_i`` per chosen encoder, ``r_gx, r_gy`` with the gripper."""
    names = output_names(n_joints)
    rows = tuple(f"x_c1_{i + 1}" for i in range(n_joints) if names[i] in outputs)
    return rows + (("r_gx", "r_gy") if GRIPPER in outputs else ())


def signal_names(outputs: tuple, n_joints: int) -> tuple:
    """The measured outputs of an output set: encoder readings ``theta_i``, ``X_gx, X_gy``."""
    names = output_names(n_joints)
    rows = tuple(names[i] for i in range(n_joints) if names[i] in outputs)
    return rows + (("X_gx", "X_gy") if GRIPPER in outputs else ())


def check_faults_names(name: str, faults, n_joints: int) -> tuple:
    """A non-empty set of fault names (a list or a comma-separated string), in ``fault_names`` order."""
    known = fault_names(n_joints)
    return known if faults is None else check_names(name, faults, known, "fault")


def check_output_set(name: str, outputs, n_joints: int) -> tuple:
    """An output set (``None``: every encoder and the gripper) as a tuple in ``output_names`` order."""
    if outputs is None:
        return output_names(n_joints)
    return check_outputs(name, outputs, n_joints)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Sensitivity:
    """Sensitivities of one output set along a trajectory (numpy float64 arrays; the leading
    ``B`` axis only for a batch of scenarios).

    Attributes:
      t: (N,) sample times in s.
      outputs: (B, N, n_out, n_faults) derivatives of the measured outputs (``output_names``).
      residuals: (B, N, n_res, n_faults) derivatives of the residuals (``residual_names``).
      nominal_outputs: (B, N, n_out) the measured outputs of the nominal run.
      nominal_residuals: (B, N, n_res) its residuals.
      residual_scale: (n_res,) the alarm threshold of each residual (V for ``x_c1``, m for
        ``r_g``): the unit the signature and the index measure residuals in.
      output_set: the outputs the FDI structure uses (names of ``jaxfdi.core.diagnosis.output_names``).
      output_names, residual_names, fault_names: the row and column names; n_joints: J.
    """

    t: np.ndarray
    outputs: np.ndarray
    residuals: np.ndarray
    nominal_outputs: np.ndarray
    nominal_residuals: np.ndarray
    residual_scale: np.ndarray
    output_set: tuple = dataclasses.field(metadata=dict(static=True))
    output_names: tuple = dataclasses.field(metadata=dict(static=True))
    residual_names: tuple = dataclasses.field(metadata=dict(static=True))
    fault_names: tuple = dataclasses.field(metadata=dict(static=True))
    n_joints: int = dataclasses.field(default=3, metadata=dict(static=True))

    @property
    def batched(self) -> bool:
        return np.ndim(self.residuals) == 4

    def take_faults(self, faults) -> Sensitivity:
        """The same sensitivities for a subset of the fault columns (names, any order kept as given)."""
        faults = list(faults)
        unknown = [f for f in faults if f not in self.fault_names]
        if unknown:
            raise ValueError(f"faults: unknown fault {unknown[0]!r}; known: {', '.join(self.fault_names)}")
        idx = [self.fault_names.index(f) for f in faults]
        return dataclasses.replace(self, outputs=self.outputs[..., idx], residuals=self.residuals[..., idx], fault_names=tuple(faults))


def nominal_scenario(
    arm: Arm | None = None, theta_start=None, theta_goal=None, *, onset: float = 0.4, move_start: float = 0.1, move_duration: float = 1.0
) -> Scenario:
    """The default move for the sensitivities: every joint from 20 % to 70 % of its range
    (unless given), fault-free and noise-free, with every fault parameter acting from ``onset`` s
    (during the motion: a sticking actuator shows only while its joint moves)."""
    arm = Arm() if arm is None else arm
    lower, upper = np.asarray(arm.lower, np.float64), np.asarray(arm.upper, np.float64)
    start = lower + 0.2 * (upper - lower) if theta_start is None else theta_start
    goal = lower + 0.7 * (upper - lower) if theta_goal is None else theta_goal
    onset = check_onset(onset)
    return make_scenarios(start, goal, arm=arm, move_start=move_start, move_duration=move_duration, onset=onset, encoder_onset=onset, gripper_onset=onset)


def check_onset(onset) -> float:
    """A finite onset >= 0 s (``ValueError`` naming ``onset``)."""
    value = as_float_array("onset", onset, ())
    check_range("onset", value, 0.0, None, unit="s")
    return float(value)


def with_onset(scenario: Scenario, onset: float) -> Scenario:
    """``scenario`` with the actuator, encoder and gripper fault onsets all at ``onset`` s."""
    batch = np.shape(scenario.theta_start)[:-1]
    sf = scenario.sensor
    sensor = dataclasses.replace(sf, onset=np.full(np.shape(sf.onset), onset), gripper_onset=np.full(batch, onset))
    return dataclasses.replace(scenario, onset=np.full(batch, onset), sensor=sensor)


def perturbed(scenario: Scenario, p, n_joints: int) -> Scenario:
    """``scenario`` (batch B) with the fault parameters ``p (B, 2J + 2)`` added."""
    sf = scenario.sensor
    sensor = dataclasses.replace(sf, bias=sf.bias + p[:, n_joints : 2 * n_joints], gripper_bias=sf.gripper_bias + p[:, 2 * n_joints :])
    return dataclasses.replace(scenario, fault=scenario.fault + p[:, :n_joints], sensor=sensor)


SIGNALS = ("measured", "gripper", "x_c1", "gripper_residual", "theta_model")


@functools.partial(jax.jit, static_argnames=("n_steps", "features"))
def tangent_run(arm: Arm, params: SimParams, scenarios: Scenario, n_steps: int, features):
    """The recorded signals ``SIGNALS`` of a noise-free batch (B) and their derivatives with
    respect to every fault parameter: ``(primal {name: (B, N, k)}, tangents {name: (B, N, k, P)})``."""
    n_joints = arm.n_joints
    n_par = 2 * n_joints + 2
    batch = scenarios.theta_start.shape[0]
    dtype = scenarios.theta_start.dtype

    def signals(p):
        _, sig = rollout(arm, params, perturbed(scenarios, p, n_joints), n_steps, True, None, features)
        return {k: sig[k] for k in SIGNALS}

    p0 = jnp.zeros((batch, n_par), dtype)
    # the same unit tangent for every scenario: each one's own derivative (scenarios are independent)
    tangent = lambda e: jax.jvp(signals, (p0,), (jnp.broadcast_to(e[None, :], (batch, n_par)),))  # noqa: E731
    primal, tangents = jax.vmap(tangent, out_axes=(None, 0))(jnp.eye(n_par, dtype=dtype))
    return primal, {k: jnp.moveaxis(v, 0, -1) for k, v in tangents.items()}


@jax.jit
def compose(arm: Arm, used, primal_all, tangent_all, primal_none, tangent_none):
    """The residuals of an output set from the two runs of a decoupled observer: ``x_c1`` and
    the model angle of a used encoder from the run with every encoder, the model angle of an
    unused one from the run with none; ``r_g = X_g - T(angles)`` and its derivative
    ``dX_g - J(angles) d(angles)``. ``used (J,)`` bool. Returns ``(x_c1, dx_c1, r_g, dr_g)``."""
    mask = used[None, None, :]
    model = jnp.where(mask, primal_all["theta_model"], primal_none["theta_model"])
    dmodel = jnp.where(mask[..., None], tangent_all["theta_model"], tangent_none["theta_model"])
    angles = jnp.where(mask, primal_all["measured"], model)
    dangles = jnp.where(mask[..., None], tangent_all["measured"], dmodel)
    r_g = primal_all["gripper"] - forward_kinematics(arm, angles)
    dr_g = tangent_all["gripper"] - jnp.einsum("bnij,bnjp->bnip", jacobian(arm, angles), dangles)
    x_c1 = jnp.where(mask, primal_all["x_c1"], 0.0)
    dx_c1 = jnp.where(mask[..., None], tangent_all["x_c1"], 0.0)
    return x_c1, dx_c1, r_g, dr_g


def assemble(subset: tuple, n_joints: int, t, params: SimParams, primal: dict, tangents: dict, x_c1, dx_c1, r_g, dr_g, batched: bool) -> Sensitivity:
    """A ``Sensitivity`` from the signals of a run (numpy)."""
    names = output_names(n_joints)
    enc = [i for i in range(n_joints) if names[i] in subset]
    grip = GRIPPER in subset
    a = lambda x: np.asarray(x, np.float64)  # noqa: E731
    out = [a(primal["measured"])[:, :, enc]] + ([a(primal["gripper"])] if grip else [])
    dout = [a(tangents["measured"])[:, :, enc]] + ([a(tangents["gripper"])] if grip else [])
    res = [a(x_c1)[:, :, enc]] + ([a(r_g)] if grip else [])
    dres = [a(dx_c1)[:, :, enc]] + ([a(dr_g)] if grip else [])
    threshold = a(params.detector.threshold)
    scale = np.concatenate([threshold[enc], np.full(2 if grip else 0, float(params.diagnosis.gripper_threshold))])
    first = (lambda x: x) if batched else (lambda x: x[0])
    return Sensitivity(
        t=a(t),
        outputs=first(np.concatenate(dout, axis=2)),
        residuals=first(np.concatenate(dres, axis=2)),
        nominal_outputs=first(np.concatenate(out, axis=2)),
        nominal_residuals=first(np.concatenate(res, axis=2)),
        residual_scale=scale,
        output_set=subset,
        output_names=signal_names(subset, n_joints),
        residual_names=residual_names(subset, n_joints),
        fault_names=fault_names(n_joints),
        n_joints=n_joints,
    )


def prepare(scenario, arm, params, n_steps, onset, dtype):
    """Checked, cast inputs: ``(arm, params, scenario batch, n_steps, batched, features, dtype)``."""
    arm = Arm() if arm is None else arm
    params = default_params() if params is None else params
    if not isinstance(arm, Arm):
        raise ValueError(f"arm must be an Arm, got {type(arm).__name__}")
    if not isinstance(params, SimParams):
        raise ValueError(f"params must be a SimParams, got {type(params).__name__}")
    if scenario is None:
        scenario = nominal_scenario(arm, onset=0.4 if onset is None else onset)
    elif not isinstance(scenario, Scenario):
        raise ValueError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    elif onset is not None:
        scenario = with_onset(scenario, check_onset(onset))
    dtype = jnp.dtype(dtype)
    if dtype not in (jnp.float32, jnp.float64):
        raise ValueError(f"dtype must be float32 or float64, got {dtype}")
    if dtype == jnp.float64 and not jax.config.jax_enable_x64:
        raise ValueError("dtype float64 needs jax.config.update('jax_enable_x64', True) before any JAX work")
    n_steps, batch = validate_inputs(arm, params, scenario, n_steps)
    if len(batch) > 1:
        raise ValueError(f"scenario must be unbatched or have one batch axis (B,), got batch shape {batch}")
    batched = bool(batch)
    scen = scenario if batched else jax.tree_util.tree_map(lambda x: np.asarray(x)[None], scenario)
    scen = dataclasses.replace(scen, seed=np.asarray(scen.seed).astype(np.uint32))
    features = batch_features(params, scen, True)._replace(noise=False, sensors=True, partial=False)
    return arm, params, scen, n_steps, batched, features, dtype


def output_sensitivities(
    scenario: Scenario | None = None,
    *,
    arm: Arm | None = None,
    params: SimParams | None = None,
    n_steps: int = DEFAULT_STEPS,
    subsets=None,
    onset: float | None = None,
    dtype=jnp.float64,
    direct: bool = False,
) -> dict:
    """``Sensitivity`` of every output set in ``subsets`` (default: every non-empty subset of
    ``output_names(J)``), as ``{output set (tuple): Sensitivity}``, with every fault column.

    The arguments are those of ``sensitivity_matrix``; ``direct`` runs the simulator once per
    output set instead of composing the sets from two runs (the same numbers for the decoupled
    servo model; always done for a coupled observer model).
    """
    arm, params, scen, n_steps, batched, features, dtype = prepare(scenario, arm, params, n_steps, onset, dtype)
    n_joints = arm.n_joints
    names = output_names(n_joints)
    if subsets is None:
        subsets = [tuple(c) for r in range(1, len(names) + 1) for c in itertools.combinations(names, r)]
    subsets = [check_output_set("outputs", s, n_joints) for s in subsets]
    arm_c, scen_c = cast_floats(arm, dtype), cast_floats(scen, dtype)
    t = np.arange(n_steps) * float(params.dt)
    run = lambda outputs: jax.device_get(tangent_run(arm_c, cast_floats(with_outputs(params, outputs), dtype), scen_c, n_steps, features))  # noqa: E731
    out = {}
    if not direct and isinstance(params.observer.model, JointModel):
        p_all, d_all = run(names)
        p_none, d_none = run((GRIPPER,))
        for s in subsets:
            used = jnp.asarray([n in s for n in names[:-1]])
            parts = jax.device_get(compose(arm_c, used, p_all, d_all, p_none, d_none))
            out[s] = assemble(s, n_joints, t, params, p_all, d_all, *parts, batched)
        return out
    for s in subsets:
        primal, tangents = run(s)
        out[s] = assemble(
            s, n_joints, t, params, primal, tangents, primal["x_c1"], tangents["x_c1"], primal["gripper_residual"], tangents["gripper_residual"], batched
        )
    return out


def sensitivity_matrix(
    scenario: Scenario | None = None,
    *,
    arm: Arm | None = None,
    params: SimParams | None = None,
    n_steps: int = DEFAULT_STEPS,
    faults=None,
    outputs=None,
    onset: float | None = None,
    dtype=jnp.float64,
    direct: bool = False,
) -> Sensitivity:
    """The derivatives of the measured outputs and residuals with respect to the fault
    parameters along a trajectory, by forward-mode autodiff through the simulator.

    Args:
      scenario: the nominal scenario, unbatched or a (B,) batch (default ``nominal_scenario``);
        its noise is ignored (the derivative of the noise-free run), its fault fields are the
        operating point the parameters are added to.
      arm, params: default ``Arm()``, ``default_params()``; ``params.diagnosis.outputs`` is
        replaced by ``outputs``.
      n_steps: horizon in samples.
      faults: fault parameters (``fault_names``; a list or ``"A1,E1"``), default all.
      outputs: the measured outputs the FDI structure uses (names of ``output_names``; default
        every encoder and the gripper).
      onset: s from which every fault parameter acts (the actuator, encoder and gripper onsets);
        default 0.4 s for the built-in move and the scenario's own onsets for a given one.
      dtype: float64 (default, needs ``jax_enable_x64``) or float32.
      direct: see ``output_sensitivities``.
    Returns:
      a ``Sensitivity``.
    """
    n_joints = (Arm() if arm is None else arm).n_joints
    outputs = check_output_set("outputs", outputs, n_joints)
    faults = check_faults_names("faults", faults, n_joints)
    sens = output_sensitivities(scenario, arm=arm, params=params, n_steps=n_steps, subsets=[outputs], onset=onset, dtype=dtype, direct=direct)[outputs]
    return sens.take_faults(faults)


# ----------------------------------------------------------------------------- signatures


def window_mask(t, window) -> np.ndarray:
    """(N,) samples inside ``window = (t0, t1)`` s (``t0 <= t < t1``; ``None``: all)."""
    t = np.asarray(t)
    if window is None:
        return np.ones(t.shape, bool)
    w = as_float_array("window", window)
    if w.shape != (2,) or not w[0] < w[1]:
        raise ValueError(f"window must be (t0, t1) in s with t0 < t1, got {window!r}")
    mask = (t >= w[0]) & (t < w[1])
    if not mask.any():
        raise ValueError(f"window ({w[0]:g}, {w[1]:g}) s holds no sample of the run (t from 0 to {float(t[-1]):g} s)")
    return mask


def stacked(sens: Sensitivity, window=None) -> np.ndarray:
    """(B, n, n_res, n_faults): the threshold-scaled residual sensitivities inside the window."""
    res = np.asarray(sens.residuals).reshape((-1,) + np.shape(sens.residuals)[-3:])
    return res[:, window_mask(sens.t, window)] / np.asarray(sens.residual_scale)[None, None, :, None]


def rms_matrix(sens: Sensitivity, window=None) -> np.ndarray:
    """(n_res, n_faults): the RMS over the window (and the scenarios) of each residual's
    sensitivity to each fault, in thresholds per unit of the fault parameter."""
    s = stacked(sens, window)
    return np.sqrt(np.mean(s * s, axis=(0, 1)))


def output_rms(sens: Sensitivity, window=None) -> np.ndarray:
    """(n_out, n_faults): the RMS over the window (and the scenarios) of each measured output's
    sensitivity to each fault (rad or m per unit of the fault parameter)."""
    out = np.asarray(sens.outputs).reshape((-1,) + np.shape(sens.outputs)[-3:])[:, window_mask(sens.t, window)]
    return np.sqrt(np.mean(out * out, axis=(0, 1)))


def check_tol(tol) -> float:
    """A threshold in (0, 1) (``ValueError`` naming ``tol``)."""
    value = as_float_array("tol", tol, ())
    check_range("tol", value, 0.0, 1.0, lo_open=True, hi_open=True)
    return float(value)


def normalised_signature(sens: Sensitivity, window=None) -> np.ndarray:
    """(n_res, n_faults): ``rms_matrix`` with each fault column divided by its largest entry
    (0 for a fault no residual sees); independent of the fault parameters' units."""
    rms = rms_matrix(sens, window)
    top = rms.max(axis=0, keepdims=True)
    return np.where(top > 0, rms / np.where(top > 0, top, 1.0), 0.0)


def signature_matrix(sens: Sensitivity, *, tol: float = DEFAULT_TOL, window=None) -> np.ndarray:
    """The fault signature matrix, (n_res, n_faults) bool: residual ``r`` responds to fault
    ``f`` when its RMS sensitivity over the window, in units of its alarm threshold, is above
    ``tol`` times the largest of fault ``f``'s column. A column of zeros: an undetectable fault."""
    tol = check_tol(tol)
    return normalised_signature(sens, window) > tol


def detectable(signature) -> np.ndarray:
    """(n_faults,) faults some residual responds to."""
    return np.asarray(signature, bool).any(axis=0)


def isolability(signature) -> np.ndarray:
    """(n_faults, n_faults) bool: faults ``i`` and ``j`` are distinguishable (both detectable,
    different signature columns); the diagonal says whether each fault is detectable."""
    sig = np.asarray(signature, bool)
    det = detectable(sig)
    differ = np.any(sig[:, :, None] != sig[:, None, :], axis=0)
    out = det[:, None] & det[None, :] & differ
    np.fill_diagonal(out, det)
    return out


def ambiguous_pairs(signature, fault_names) -> list:
    """Pairs ``(f, g)`` of detectable faults with the same signature: the residuals cannot
    tell them apart (reported ambiguous, not mis-isolated)."""
    sig = np.asarray(signature, bool)
    det = detectable(sig)
    n = sig.shape[1]
    return [(fault_names[i], fault_names[j]) for i in range(n) for j in range(i + 1, n) if det[i] and det[j] and np.array_equal(sig[:, i], sig[:, j])]


def undetectable(signature, fault_names) -> list:
    """Faults no residual responds to."""
    return [f for f, d in zip(fault_names, detectable(signature)) if not d]


def isolable_faults(signature, fault_names) -> list:
    """Faults that are detectable and distinguishable from every other fault of the columns."""
    iso = isolability(signature)
    n = iso.shape[0]
    return [fault_names[i] for i in range(n) if all(iso[i, j] for j in range(n))]


@dataclasses.dataclass(frozen=True)
class IsolabilityIndex:
    """The quantitative isolability of a set of faults.

    angle: smallest angle in degrees (0 to 90) between two fault directions (the residual
      sensitivities stacked over the window and the scenarios, threshold-scaled); 90 for a
      single fault, 0 when one is undetectable.
    pair: the two faults at that angle (``None`` for a single fault).
    angles: (n_faults, n_faults) every pairwise angle in degrees.
    condition: condition number of the stacked block with unit columns (1: orthogonal fault
      directions; inf: some fault or combination leaves no trace).
    """

    angle: float
    pair: tuple | None
    angles: np.ndarray
    condition: float


def isolability_index(sens: Sensitivity, *, faults=None, window=None) -> IsolabilityIndex:
    """``IsolabilityIndex`` of the faults ``faults`` (default every column of ``sens``)."""
    if faults is not None:
        sens = sens.take_faults(check_faults_names("faults", faults, sens.n_joints))
    s = stacked(sens, window)
    v = s.reshape(-1, s.shape[-1])
    norm = np.linalg.norm(v, axis=0)
    unit = v / np.where(norm > 0, norm, 1.0)[None, :]
    cos = np.clip(np.abs(unit.T @ unit), 0.0, 1.0)
    angles = np.degrees(np.arccos(cos))
    dead = norm <= 0
    angles[dead, :] = 0.0
    angles[:, dead] = 0.0
    np.fill_diagonal(angles, 0.0)
    n = v.shape[1]
    if n < 2:
        angle, pair = (90.0 if n == 1 and not dead.all() else 0.0), None
    else:
        iu = np.triu_indices(n, 1)
        k = int(np.argmin(angles[iu]))
        i, j = iu[0][k], iu[1][k]
        angle, pair = float(angles[i, j]), (sens.fault_names[i], sens.fault_names[j])
    sv = np.linalg.svd(unit, compute_uv=False)
    condition = float(sv[0] / sv[-1]) if sv.size and sv[-1] > sv[0] * 1e-14 and not dead.any() else float("inf")
    return IsolabilityIndex(angle=angle, pair=pair, angles=angles, condition=condition)


# ----------------------------------------------------------------------------- output selection


@dataclasses.dataclass(frozen=True)
class Candidate:
    """One output set tried by ``select_outputs``: whether it isolates the faults, and its index."""

    outputs: tuple
    isolates: bool
    angle: float
    condition: float
    ambiguous: list
    undetectable: list


@dataclasses.dataclass(frozen=True)
class Selection:
    """The result of ``select_outputs``.

    outputs: the chosen output set (the smallest that isolates every requested fault; the
      largest index among those of that size).
    faults: the requested faults.
    signature: (n_res, n_faults) its signature matrix; residual_names: its rows.
    pairs: the fault/residual pairs of the chosen set (which residual responds to which fault).
    index: its ``IsolabilityIndex``.
    candidates: every output set tried, smallest first.
    """

    outputs: tuple
    faults: tuple
    signature: np.ndarray
    residual_names: tuple
    pairs: list
    index: IsolabilityIndex
    candidates: list


def select_outputs(
    faults=None,
    scenario: Scenario | None = None,
    *,
    sensitivities: dict | None = None,
    arm: Arm | None = None,
    params: SimParams | None = None,
    n_steps: int = DEFAULT_STEPS,
    onset: float | None = None,
    tol: float = DEFAULT_TOL,
    window=None,
    dtype=jnp.float64,
) -> Selection:
    """The smallest set of measured outputs whose residual signatures isolate every requested
    fault (each detectable, and distinguishable from every other requested one), ties broken by
    the largest ``isolability_index`` angle; exhaustive over the non-empty subsets of
    ``output_names(J)`` (``X_g`` counts as one sensor).

    ``sensitivities``: the ``{output set: Sensitivity}`` of ``output_sensitivities`` (computed
    from ``scenario``, ``arm``, ``params``, ``n_steps``, ``onset``, ``dtype`` when not given).
    ``ValueError`` when no output set isolates them.
    """
    tol = check_tol(tol)
    if sensitivities is None:
        sensitivities = output_sensitivities(scenario, arm=arm, params=params, n_steps=n_steps, onset=onset, dtype=dtype)
    if not sensitivities:
        raise ValueError("sensitivities must hold at least one output set")
    n_joints = next(iter(sensitivities.values())).n_joints
    faults = check_faults_names("faults", faults, n_joints)
    cands = []
    for subset, sens in sensitivities.items():
        s = sens.take_faults(faults)
        sig = signature_matrix(s, tol=tol, window=window)
        amb, dead = ambiguous_pairs(sig, faults), undetectable(sig, faults)
        idx = isolability_index(s, window=window)
        cands.append(Candidate(outputs=subset, isolates=not amb and not dead, angle=idx.angle, condition=idx.condition, ambiguous=amb, undetectable=dead))
    cands.sort(key=lambda c: (len(c.outputs), -c.angle))
    good = [c for c in cands if c.isolates]
    if not good:
        always = sorted(set.intersection(*(set(c.undetectable) for c in cands)), key=faults.index)
        why = (
            f"{', '.join(always)} {'leaves' if len(always) == 1 else 'leave'} no trace in any output along this run"
            if always
            else "some pair has the same signature in every output set"
        )
        best = min(cands, key=lambda c: (len(c.ambiguous) + len(c.undetectable), len(c.outputs)))
        raise ValueError(
            f"faults: no set of measured outputs isolates {', '.join(faults)}: {why} "
            f"(closest: {'+'.join(best.outputs)}, ambiguous {best.ambiguous or 'none'}, undetectable {best.undetectable or 'none'})"
        )
    chosen = good[0]
    sens = sensitivities[chosen.outputs].take_faults(faults)
    sig = signature_matrix(sens, tol=tol, window=window)
    pairs = [(f, r) for j, f in enumerate(faults) for i, r in enumerate(sens.residual_names) if sig[i, j]]
    return Selection(
        outputs=chosen.outputs,
        faults=faults,
        signature=sig,
        residual_names=sens.residual_names,
        pairs=pairs,
        index=isolability_index(sens, window=window),
        candidates=cands,
    )


# ----------------------------------------------------------------------------- inverse sensitivity


@dataclasses.dataclass(frozen=True)
class InverseEstimate:
    """Least-squares fault parameters from residual deviations (``inverse_sensitivity``).

    estimate: (B, n_faults) or (n_faults,) the parameters (k, rad, m as ``fault_unit``).
    fault_names: the columns.
    residual_rms: (B,) or () RMS of what the fit leaves, in thresholds.
    deviation_rms: (B,) or () RMS of the deviations themselves, in thresholds.
    condition: condition number of the stacked sensitivity block (threshold-scaled).
    rank: its numerical rank (below ``n_faults``: some faults cannot be separated).
    """

    estimate: np.ndarray
    fault_names: tuple
    residual_rms: np.ndarray
    deviation_rms: np.ndarray
    condition: float
    rank: int


def residuals_of(sens: Sensitivity, trajectory: Trajectory) -> np.ndarray:
    """The residuals of ``sens``'s output set from a recorded ``Trajectory`` ((B,) N, n_res):
    ``x_c1`` on the chosen encoders, ``r_g`` with the gripper. Simulate it with the same outputs."""
    names = output_names(sens.n_joints)
    enc = [i for i, n in enumerate(names[:-1]) if n in sens.output_set]
    parts = [np.asarray(trajectory.x_c1, np.float64)[..., enc]]
    if GRIPPER in sens.output_set:
        parts.append(np.asarray(trajectory.gripper_residual, np.float64))
    return np.concatenate(parts, axis=-1)


def inverse_sensitivity(sens: Sensitivity, observed, *, window=None, rcond: float = 1e-10) -> InverseEstimate:
    """Fault parameters that best explain observed residuals, by least squares on the
    sensitivity matrix: ``min_p sum_{n in window} |W (r_n - r_nominal,n - S_n p)|^2`` with ``W``
    the inverse alarm thresholds (linear in ``p``: valid for small faults).

    Args:
      sens: the ``Sensitivity`` of the output set that computed the residuals.
      observed: the residuals ((B,) N, n_res) of ``sens.residual_names``, or a recorded
        ``Trajectory`` (``jaxfdi.simulate(..., record=True)`` with the same outputs and horizon).
      window: (t0, t1) s, the samples used (default all).
    """
    if isinstance(observed, Trajectory):
        observed = residuals_of(sens, observed)
    obs = numeric_array("observed", observed).astype(np.float64)
    nominal = np.asarray(sens.nominal_residuals)
    if obs.shape != nominal.shape:
        raise ValueError(
            f"observed must have shape {nominal.shape} (the residuals {', '.join(sens.residual_names)} over {len(sens.t)} samples), got {obs.shape}"
        )
    if not np.all(np.isfinite(obs)):
        raise ValueError("observed must be finite (no NaN or inf)")
    mask = window_mask(sens.t, window)
    scale = np.asarray(sens.residual_scale)
    dev = (obs - nominal).reshape((-1,) + nominal.shape[-2:])[:, mask] / scale[None, None, :]
    s = stacked(sens, window)  # (B, n, n_res, n_faults)
    b = dev.shape[0]
    est, left, cond, rank = [], [], [], []
    for k in range(b):
        a = s[k].reshape(-1, s.shape[-1])
        y = dev[k].reshape(-1)
        p, _, r, sv = np.linalg.lstsq(a, y, rcond=rcond)
        est.append(p)
        left.append(np.sqrt(np.mean((y - a @ p) ** 2)))
        rank.append(int(r))
        cond.append(float(sv[0] / sv[-1]) if sv.size and sv[-1] > 0 else float("inf"))
    dev_rms = np.sqrt(np.mean(dev.reshape(b, -1) ** 2, axis=1))
    first = (lambda x: np.asarray(x)) if sens.batched else (lambda x: np.asarray(x)[0])
    return InverseEstimate(
        estimate=first(est), fault_names=sens.fault_names, residual_rms=first(left), deviation_rms=first(dev_rms), condition=max(cond), rank=min(rank)
    )


def with_faults(scenario: Scenario, values: dict) -> Scenario:
    """``scenario`` (concrete) with fault parameters added: ``{name: value}`` of ``fault_names``
    (k for ``A``, rad for ``E``, m for ``G``), acting from the scenario's onsets; checked like
    ``make_scenarios`` (an actuator level must stay in [0, 1])."""
    n_joints = np.shape(scenario.theta_start)[-1]
    names = fault_names(n_joints)
    p = np.zeros(len(names))
    for name, value in values.items():
        if name not in names:
            raise ValueError(f"faults: unknown fault {name!r}; known: {', '.join(names)}")
        p[names.index(name)] = float(as_float_array(f"fault {name}", value, ()))
    batch = np.shape(scenario.theta_start)[:-1]
    out = perturbed(
        jax.tree_util.tree_map(lambda x: np.asarray(x).reshape((-1,) + np.shape(x)[len(batch) :]), scenario),
        np.broadcast_to(p, (max(1, int(np.prod(batch, dtype=int))), p.size)),
        n_joints,
    )
    out = jax.tree_util.tree_map(lambda x: np.asarray(x).reshape(batch + np.shape(x)[1:]), out)
    check_range("fault (actuator level k)", np.asarray(out.fault), 0.0, 1.0)
    return out
