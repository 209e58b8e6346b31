"""Forward-mode sensitivity runs: the derivatives of a noise-free simulator run's outputs and
residuals with respect to every fault parameter (``jax.jvp`` on a batch of unit tangents), and
the ``Sensitivity`` record that holds them.

For the decoupled servo model of the FDI structure every output set is composed, exactly, from
two runs (every encoder used, no encoder used): each joint's observer depends only on its own
encoder. A coupled observer model (``RigidArm``) runs the simulator once per output set.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
from collections.abc import Iterable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from numpy.typing import ArrayLike, DTypeLike

from jaxfdi._validation import check_dtype
from jaxfdi.core.arm import Arm, forward_kinematics, jacobian
from jaxfdi.core.diagnosis import GRIPPER, output_names
from jaxfdi.core.plant import JointModel
from jaxfdi.sensitivity.names import DEFAULT_STEPS, Names, check_faults_names, check_onset, check_output_set, fault_names, residual_names, signal_names
from jaxfdi.sim.loop import Features, rollout
from jaxfdi.sim.params import SimParams, default_params, with_outputs
from jaxfdi.sim.records import Scenario
from jaxfdi.sim.run import batch_features, cast_floats, prepare_batch
from jaxfdi.sim.scenarios import make_scenarios

SIGNALS = ("measured", "gripper", "x_c1", "gripper_residual", "theta_model")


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
        """Whether the arrays have the leading scenario axis ``B``."""
        return np.ndim(self.residuals) == 4

    def take_faults(self, faults: Iterable[str]) -> Sensitivity:
        """The same sensitivities for a subset of the fault columns (names, any order kept as given)."""
        faults = list(faults)
        unknown = [f for f in faults if f not in self.fault_names]
        if unknown:
            raise ValueError(f"faults: unknown fault {unknown[0]!r}; known: {', '.join(self.fault_names)}")
        idx = [self.fault_names.index(f) for f in faults]
        return dataclasses.replace(self, outputs=self.outputs[..., idx], residuals=self.residuals[..., idx], fault_names=tuple(faults))


def nominal_scenario(
    arm: Arm | None = None,
    theta_start: ArrayLike | None = None,
    theta_goal: ArrayLike | None = None,
    *,
    onset: float = 0.4,
    move_start: float = 0.1,
    move_duration: float = 1.0,
) -> Scenario:
    """The default move for the sensitivities: every joint from 20 % to 70 % of its range
    (unless ``theta_start``, ``theta_goal`` (J,) rad are given), fault-free and noise-free, with
    every fault parameter acting from ``onset`` s (during the motion: a sticking actuator shows
    only while its joint moves); the move starts at ``move_start`` s and lasts ``move_duration`` s.
    Returns an unbatched ``Scenario``."""
    arm = Arm() if arm is None else arm
    lower, upper = np.asarray(arm.lower, np.float64), np.asarray(arm.upper, np.float64)
    start = lower + 0.2 * (upper - lower) if theta_start is None else theta_start
    goal = lower + 0.7 * (upper - lower) if theta_goal is None else theta_goal
    onset = check_onset(onset)
    return make_scenarios(start, goal, arm=arm, move_start=move_start, move_duration=move_duration, onset=onset, encoder_onset=onset, gripper_onset=onset)


def with_onset(scenario: Scenario, onset: float) -> Scenario:
    """``scenario`` (any batch shape) with the actuator, encoder and gripper fault onsets all at ``onset`` s."""
    batch = np.shape(scenario.theta_start)[:-1]
    sf = scenario.sensor
    sensor = dataclasses.replace(sf, onset=np.full(np.shape(sf.onset), onset), gripper_onset=np.full(batch, onset))
    return dataclasses.replace(scenario, onset=np.full(batch, onset), sensor=sensor)


def perturbed(scenario: Scenario, p: ArrayLike, n_joints: int) -> Scenario:
    """``scenario`` (batch B) with the fault parameters ``p (B, 2J + 2)`` (k, rad, m in
    ``fault_names`` order) added to its actuator levels, encoder biases and gripper bias."""
    sf = scenario.sensor
    sensor = dataclasses.replace(sf, bias=sf.bias + p[:, n_joints : 2 * n_joints], gripper_bias=sf.gripper_bias + p[:, 2 * n_joints :])
    return dataclasses.replace(scenario, fault=scenario.fault + p[:, :n_joints], sensor=sensor)


@functools.partial(jax.jit, static_argnames=("n_steps", "features"))
def tangent_run(arm: Arm, params: SimParams, scenarios: Scenario, n_steps: int, features: Features) -> tuple[dict, dict]:
    """The recorded signals ``SIGNALS`` of a noise-free batch (B) and their derivatives with
    respect to every fault parameter: ``(primal {name: (B, N, k)}, tangents {name: (B, N, k, P)})``
    with ``P = 2J + 2`` (per unit of k, rad, m)."""
    n_joints = arm.n_joints
    n_par = 2 * n_joints + 2
    batch = scenarios.theta_start.shape[0]
    dtype = scenarios.theta_start.dtype

    def signals(p):
        _, sig = rollout(arm, params, perturbed(scenarios, p, n_joints), n_steps, True, features)
        return {k: sig[k] for k in SIGNALS}

    p0 = jnp.zeros((batch, n_par), dtype)
    # the same unit tangent for every scenario: each one's own derivative (scenarios are independent)
    tangent = lambda e: jax.jvp(signals, (p0,), (jnp.broadcast_to(e[None, :], (batch, n_par)),))  # noqa: E731
    primal, tangents = jax.vmap(tangent, out_axes=(None, 0))(jnp.eye(n_par, dtype=dtype))
    return primal, {k: jnp.moveaxis(v, 0, -1) for k, v in tangents.items()}


@jax.jit
def compose(arm: Arm, used: jax.Array, primal_all: dict, tangent_all: dict, primal_none: dict, tangent_none: dict) -> tuple:
    """The residuals of an output set from the two runs of a decoupled observer: ``x_c1`` and
    the model angle of a used encoder from the run with every encoder, the model angle of an
    unused one from the run with none; ``r_g = X_g - T(angles)`` and its derivative
    ``dX_g - J(angles) d(angles)``. ``used (J,)`` bool. Returns ``(x_c1 (B, N, J) V,
    dx_c1 (B, N, J, P), r_g (B, N, 2) m, dr_g (B, N, 2, P))``."""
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


def assemble(
    subset: tuple[str, ...],
    n_joints: int,
    t: ArrayLike,
    params: SimParams,
    primal: dict,
    tangents: dict,
    x_c1: ArrayLike,
    dx_c1: ArrayLike,
    r_g: ArrayLike,
    dr_g: ArrayLike,
    batched: bool,
) -> Sensitivity:
    """A ``Sensitivity`` (numpy float64) of output set ``subset`` from the signals of a run:
    ``t (N,)`` s, the ``primal``/``tangents`` of ``tangent_run`` and the residuals ``x_c1 (B, N, J)``,
    ``r_g (B, N, 2)`` with their derivatives (``compose``); ``batched=False`` drops the B axis."""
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


class Prepared(NamedTuple):
    """Checked inputs of a sensitivity run (``prepare``)."""

    arm: Arm
    params: SimParams
    scenarios: Scenario  # (B,) batch, uint32 seeds
    n_steps: int
    batched: bool  # whether the caller gave a batch (else B = 1, dropped from the results)
    features: Features  # noise off, sensors on, no partial faults
    dtype: jnp.dtype


def prepare(scenario: Scenario | None, arm: Arm | None, params: SimParams | None, n_steps: int, onset: float | None, dtype: DTypeLike) -> Prepared:
    """Checked, cast inputs of a sensitivity run (``Prepared``): the defaults filled in
    (``Arm()``, ``default_params()``, ``nominal_scenario`` with ``onset``, default 0.4 s), a
    given scenario's onsets moved to ``onset`` s, an unbatched scenario made a (1,) batch."""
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
    dtype = check_dtype(dtype)
    _, scen, n_steps, batch = prepare_batch(arm, params, scenario, n_steps)
    if len(batch) > 1:
        raise ValueError(f"scenario must be unbatched or have one batch axis (B,), got batch shape {batch}")
    batched = bool(batch)
    features = batch_features(params, scen, True)._replace(noise=False, sensors=True, partial=False)
    return Prepared(arm, params, scen, n_steps, batched, features, dtype)


def every_output_set(n_joints: int) -> list[tuple[str, ...]]:
    """Every non-empty subset of ``output_names(J)`` (``2**(J+1) - 1`` sets), smallest first."""
    names = output_names(n_joints)
    return [tuple(c) for r in range(1, len(names) + 1) for c in itertools.combinations(names, r)]


def output_sensitivities(
    scenario: Scenario | None = None,
    *,
    arm: Arm | None = None,
    params: SimParams | None = None,
    n_steps: int = DEFAULT_STEPS,
    subsets: Sequence[Names] | None = None,
    onset: float | None = None,
    dtype: DTypeLike = jnp.float64,
    direct: bool = False,
) -> dict[tuple[str, ...], Sensitivity]:
    """``Sensitivity`` of every output set in ``subsets`` (default: every non-empty subset of
    ``output_names(J)``), as ``{output set (tuple): Sensitivity}``, with every fault column.

    The arguments are those of ``sensitivity_matrix``; ``direct`` runs the simulator once per
    output set instead of composing the sets from two runs (the same numbers for the decoupled
    servo model; always done for a coupled observer model).
    """
    arm, params, scen, n_steps, batched, features, dtype = prepare(scenario, arm, params, n_steps, onset, dtype)
    n_joints = arm.n_joints
    names = output_names(n_joints)
    subsets = every_output_set(n_joints) if subsets is None else subsets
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
    faults: Names = None,
    outputs: Names = None,
    onset: float | None = None,
    dtype: DTypeLike = jnp.float64,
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
      a ``Sensitivity``: ``outputs ((B,) N, n_out, n_faults)`` in rad or m, ``residuals ((B,) N,
      n_res, n_faults)`` in V or m, per unit of each fault parameter (k, rad, m).
    """
    n_joints = (Arm() if arm is None else arm).n_joints
    outputs = check_output_set("outputs", outputs, n_joints)
    faults = check_faults_names("faults", faults, n_joints)
    sens = output_sensitivities(scenario, arm=arm, params=params, n_steps=n_steps, subsets=[outputs], onset=onset, dtype=dtype, direct=direct)[outputs]
    return sens.take_faults(faults)
