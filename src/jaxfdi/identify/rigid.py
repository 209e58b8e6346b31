"""The coupled rigid arm fitted to recorded joint torques ``tau`` (N m) or motor voltages ``u``
(V) and encoder readings ``y`` (rad), through its inverse dynamics (``jaxfdi.dynamics``).

Velocities and accelerations come from a Savitzky-Golay differentiator of ``y``, and the
recorded signal goes through the same filter (``jaxfdi.identify.smoothing``). The model
predicts the recorded signal from them: ``tau_hat = M(q) a + h(q, v) + friction(v)``
(``mass_matrix``, ``bias``, ``friction``), or for voltages ``u_hat = (tau_hat + k_omega v) /
k_u``, the motor's ``tau_m = k_u u - k_omega v`` solved for ``u`` (``motor_torque``). The fit
minimises the mean over joints of the squared error relative to each joint's mean square signal
(each joint counts alike, whatever its torque) by L-BFGS (optax) in unconstrained parameters:
the log of every positive field, the logit of each centre of mass over its link's length (it
stays on the link). Lengths, gravity, the Coulomb width, gear ratios and winding resistances
are the nominal arm's (``kt`` and ``ke`` carry the motor's two gains).

The inverse dynamics is linear in the base parameters (``jaxfdi.identify.base``): the fitted
masses, centres of mass and inertias are one point of a set that predicts the same torques.
The report gives the base parameters the recordings identify (the regressor's rank) and names
the combinations they do not, and the Gauss-Newton view of the same in the fitted fields.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi.batching import Progress
from jaxfdi.data.recording import Recording, pad_recordings
from jaxfdi.dynamics import RigidArm, check_rigid, motor_torque, rigid_arm
from jaxfdi.identify.base import BaseParameters, base_parameters, inverse_dynamics, regressor, standard_names, standard_parts
from jaxfdi.identify.optimize import Minimum, minimize
from jaxfdi.identify.servo import pick_dtype
from jaxfdi.identify.smoothing import DEFAULT_ORDER, DEFAULT_SMOOTHING, derivatives, matched, matched_velocity, window_samples
from jaxfdi.identify.stats import Uncertainty, gauss_newton, split_recordings, take

MECHANICS = ("masses", "com", "inertia", "armature", "viscous", "coulomb")
MOTOR = ("torque_constant", "back_emf")
FITTABLE = MECHANICS + MOTOR
SIGNALS = ("tau", "u")


def encode(arm: RigidArm, fields: tuple) -> np.ndarray:
    """The unconstrained ``z`` of ``fields`` of ``arm``: log, or logit of ``com / lengths``."""
    parts = []
    for f in fields:
        v = np.asarray(getattr(arm, f), np.float64)
        parts.append(np.log(v / (np.asarray(arm.lengths) - v)) if f == "com" else np.log(v))
    return np.concatenate(parts)


def decode(z, template: RigidArm, fields: tuple) -> RigidArm:
    """``template`` with ``fields`` from ``z`` (``encode``'s inverse; differentiable)."""
    n = template.n_joints
    values = {}
    for i, f in enumerate(fields):
        zi = z[i * n : (i + 1) * n]
        values[f] = jnp.asarray(template.lengths, z.dtype) * jax.nn.sigmoid(zi) if f == "com" else jnp.exp(zi)
    return dataclasses.replace(template, **values)


def motor_gains(arm: RigidArm, dtype) -> tuple:
    """``(k_u (J,) N m/V, k_omega (J,) N m s/rad)`` of ``tau_m = k_u u - k_omega omega``."""
    zero, one = jnp.zeros(arm.n_joints, dtype), jnp.ones(arm.n_joints, dtype)
    return motor_torque(arm, zero, one), -motor_torque(arm, one, zero)


def predict(arm: RigidArm, data: dict, voltages: bool):
    """The recorded signal the model predicts at the samples ``q, v, a, w (n, J)`` of ``data``
    (``motion``): torques in N m, or with ``voltages`` the motor voltages in V. The terms linear
    in the velocity (viscous friction, back-EMF) take the matched velocity ``w``."""
    q, v, a, w = data["q"], data["v"], data["a"], data["w"]
    tau = inverse_dynamics(arm, q, v, a) + jnp.asarray(arm.viscous, q.dtype)[None] * (w - v)
    if not voltages:
        return tau
    k_u, k_w = motor_gains(arm, q.dtype)
    return (tau + k_w[None] * w) / k_u[None]


def rigid_residuals(z, data: dict, fields: tuple, voltages: bool):
    """The prediction errors (n J,) relative to each joint's RMS signal, over the root of their
    count, at the training samples of ``data`` (``q, v, a, target (n, J)``, ``rms (J,)``)."""
    arm = decode(z, data["template"], fields)
    err = (predict(arm, data, voltages) - data["target"]) / data["rms"][None]
    return err.reshape(-1) * jax.lax.rsqrt(jnp.asarray(err.size, err.dtype))


def rigid_loss(z, data: dict, fields: tuple, voltages: bool):
    """Mean over joints of the squared prediction error relative to the joint's mean square
    signal (the sum of squares of ``rigid_residuals``)."""
    r = rigid_residuals(z, data, fields, voltages)
    return jnp.vdot(r, r)


@functools.lru_cache(maxsize=16)
def loss_of(fields: tuple, voltages: bool):
    """``(rigid_loss, rigid_residuals)`` with their static settings, one object per setting
    (``optimize`` compiles once per function object)."""
    return tuple(functools.partial(f, fields=fields, voltages=voltages) for f in (rigid_loss, rigid_residuals))


def motion(rec: Recording, signal: str, window: int, order: int, dtype) -> dict:
    """The valid samples of a batch as the fit's data, every ``stride(window)``-th: ``q, v, a,
    target (n, J)`` (the local fit of ``y``, the matched filter of the signal), the matched
    velocity ``w (n, J)`` and the per-joint ``rms (J,)`` of the target."""
    mask = np.asarray(rec.mask, bool)
    q, v, a, valid = derivatives(np.asarray(rec.y), mask, rec.dt, window, order)
    valid &= (np.arange(valid.shape[1]) % stride(window) == 0)[None]
    target = matched(np.asarray(getattr(rec, signal)), mask, window, order, rec.dt)
    w = matched_velocity(np.asarray(rec.y), mask, window, order, rec.dt)
    pick = lambda x: jnp.asarray(x[valid], dtype)  # noqa: E731
    rms = np.sqrt(np.mean(target[valid] ** 2, axis=0))
    return dict(q=pick(q), v=pick(v), a=pick(a), w=pick(w), target=pick(target), rms=jnp.asarray(np.maximum(rms, 1e-12), dtype))


def stride(window: int) -> int:
    """Every how many samples the fit reads: the filtered signals change little over a tenth
    of the window, so the samples between add cost, not information."""
    return max(1, window // 10)


@dataclasses.dataclass(frozen=True)
class RigidFit:
    """The identified coupled arm and what the data say about it.

    Attributes:
      arm: the identified ``RigidArm`` (checked); the fields not fitted are the nominal arm's.
      fields: the fitted fields (each (J,)).
      signal: ``"tau"`` (torques, N m) or ``"u"`` (voltages, V), what the model predicts.
      window: the differentiator's window in samples (``smoothing``).
      train_error, validation_error: (J,) RMS prediction error over the joint's RMS signal on
        the training and validation recordings (nan without validation recordings).
      validation_rms: (J,) the validation RMS error in the signal's unit.
      validation_total: RMS error over RMS signal of all joints of the validation together.
      uncertainty: Gauss-Newton standard errors and null directions in the fitted fields
        (``masses1``, ...), on the relative residuals of the training recordings.
      base: the base parameters the training recordings identify (``identify.base``).
      minimum: the optimiser's record.
      train, validation: the recordings' sources on each side of the split.
    """

    arm: RigidArm
    fields: tuple
    signal: str
    window: int
    train_error: np.ndarray
    validation_error: np.ndarray
    validation_rms: np.ndarray
    validation_total: float
    uncertainty: Uncertainty
    base: BaseParameters
    minimum: Minimum
    train: tuple
    validation: tuple

    def as_dict(self) -> dict:
        """JSON-ready summary (the arm's fields in their units, errors relative)."""
        arm = {f: np.asarray(getattr(self.arm, f)).tolist() for f in self.fields}
        errors = {k: np.asarray(getattr(self, k)).tolist() for k in ("train_error", "validation_error", "validation_rms")}
        evals = dict(evals=self.minimum.evals, iterations=self.minimum.iterations, converged=self.minimum.converged, loss=self.minimum.loss)
        head = dict(plant="rigid", signal=self.signal, window_samples=self.window, train=list(self.train), validation=list(self.validation))
        tail = dict(validation_total=self.validation_total, uncertainty=self.uncertainty.as_dict(), base=self.base.as_dict(), optimizer=evals)
        return head | dict(arm=arm) | errors | tail


def rigid_batch(recordings, signal: str | None) -> tuple[Recording, str]:
    """One padded batch and the signal to fit (default: torques where recorded, else voltages)."""
    rec = recordings if isinstance(recordings, Recording) and np.ndim(recordings.t) == 2 else None
    if rec is None:
        rec = pad_recordings([recordings] if isinstance(recordings, Recording) else recordings)
    if signal is None:
        signal = "tau" if rec.tau is not None else "u"
    if signal not in SIGNALS:
        raise ValueError(f"signal must be one of {', '.join(SIGNALS)} (joint torques in N m or motor voltages in V), got {signal!r}")
    if getattr(rec, signal) is None:
        raise ValueError(f"{rec.source[0]}: signal {signal!r} is not recorded ({'tau1..tauJ' if signal == 'tau' else 'u1..uJ'} missing)")
    return rec, signal


def check_fields(fields, signal: str) -> tuple:
    """The fitted fields (default: the mechanics, and the motor for voltages), checked."""
    if fields is None:
        return MECHANICS + (MOTOR if signal == "u" else ())
    fields = tuple(fields)
    unknown = [f for f in fields if f not in FITTABLE]
    if unknown or not fields or len(set(fields)) != len(fields):
        raise ValueError(f"fields must be distinct names among {', '.join(FITTABLE)}, got {list(fields)}")
    if signal == "tau" and any(f in MOTOR for f in fields):
        raise ValueError(f"the motor's {', '.join(f for f in fields if f in MOTOR)} do not act on recorded joint torques: fit them from voltages")
    return tuple(f for f in FITTABLE if f in fields)  # a fixed order: one compiled loss per set


def positive_start(arm: RigidArm, fields: tuple) -> RigidArm:
    """The start with every fitted field > 0 (the log needs it) and centres of mass inside
    their links: a zero field starts at 1e-3 of its kind's largest value, or 1e-3."""
    values = {}
    for f in fields:
        v = np.asarray(getattr(arm, f), np.float64)
        floor = 1e-3 * max(float(np.max(v)), 1.0 if f != "com" else float(np.min(arm.lengths)))
        values[f] = np.clip(v, floor, np.asarray(arm.lengths) * 0.999) if f == "com" else np.maximum(v, floor)
    return dataclasses.replace(arm, **values)


def fit_rigid(
    recordings,
    *,
    nominal: RigidArm | None = None,
    signal: str | None = None,
    fields=None,
    validation=0.25,
    smoothing: float = DEFAULT_SMOOTHING,
    order: int = DEFAULT_ORDER,
    method: str = "lbfgs",
    max_evals: int = 600,
    tol: float = 1e-10,
    learning_rate: float = 0.01,
    dtype=None,
    progress: Progress | None = None,
) -> RigidFit:
    """Identifies the coupled arm from recordings of torques or voltages and angles (module
    docstring: the method).

    Args:
      recordings: a ``Recording``, a padded batch or a list of them, with ``tau`` or ``u``.
      nominal: the arm to start from, whose other fields stay (default ``rigid_arm()``; its
        joint count must be the recordings').
      signal: ``"tau"`` or ``"u"`` (default: ``tau`` where recorded).
      fields: the ``RigidArm`` fields to fit (default ``MECHANICS``, and ``MOTOR`` for
        voltages).
      validation: the recordings held out (``stats.split_recordings``).
      smoothing: the differentiator's window in s; order: its polynomial degree.
      method, max_evals, tol, learning_rate, dtype, progress: as ``fit_servo``.
    """
    rec, signal = rigid_batch(recordings, signal)
    nominal = check_rigid(rigid_arm() if nominal is None else nominal)
    if nominal.n_joints != rec.n_joints:
        raise ValueError(f"nominal arm has {nominal.n_joints} joints, the recordings {rec.n_joints}")
    fields, dtype = check_fields(fields, signal), pick_dtype(dtype)
    window = window_samples(smoothing, rec.dt, order)
    train, val = split_recordings(np.shape(rec.y)[0], validation)
    data = motion(take(rec, train), signal, window, order, dtype)
    start = positive_start(nominal, fields)
    data["template"] = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), start)
    (loss, residuals), voltages = loss_of(fields, signal == "u"), signal == "u"
    z0 = jnp.asarray(encode(start, fields), dtype)
    best = minimize(loss, z0, data, method=method, residuals=residuals, max_evals=max_evals, tol=tol, learning_rate=learning_rate, progress=progress)
    arm = decode(jnp.asarray(best.x, dtype), data["template"], fields)
    arm = check_rigid(jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), arm))
    errors = lambda d: prediction_errors(arm, d, voltages)  # noqa: E731
    train_err = errors(data)[0]
    nan = np.full(rec.n_joints, np.nan)
    val_err, val_rms, val_total = errors(motion(take(rec, val), signal, window, order, dtype)) if val.size else (nan, nan, float("nan"))
    return RigidFit(
        arm=arm,
        fields=fields,
        signal=signal,
        window=window,
        train_error=train_err,
        validation_error=val_err,
        validation_rms=val_rms,
        validation_total=val_total,
        uncertainty=rigid_uncertainty(arm, data, fields, voltages),
        base=rigid_base(arm, data, voltages),
        minimum=best,
        train=tuple(rec.source[i] for i in train),
        validation=tuple(rec.source[i] for i in val),
    )


def prediction_errors(arm: RigidArm, data: dict, voltages: bool) -> tuple:
    """``(relative (J,), rms (J,), total)``: the RMS prediction error per joint over the joint's
    RMS signal, in the signal's unit, and over all joints together (relative)."""
    arm = jax.tree_util.tree_map(lambda x: jnp.asarray(x, data["q"].dtype), arm)
    err = np.asarray(predict(arm, data, voltages) - data["target"], np.float64)
    target = np.asarray(data["target"], np.float64)
    rms = np.sqrt(np.mean(err**2, axis=0))
    return rms / np.sqrt(np.mean(target**2, axis=0)), rms, float(np.sqrt(np.sum(err**2) / np.sum(target**2)))


@functools.partial(jax.jit, static_argnames=("fields", "voltages"))
def rigid_jacobian(p, data: dict, fields: tuple, voltages: bool):
    """``(residuals (n J,), Jacobian (n J, P))`` of the relative prediction errors in the fitted
    fields' physical values ``p`` (field-major, as ``encode``), by forward mode."""
    n = data["template"].n_joints

    def residual(p):
        arm = dataclasses.replace(data["template"], **{f: p[i * n : (i + 1) * n] for i, f in enumerate(fields)})
        return ((predict(arm, data, voltages) - data["target"]) / data["rms"][None]).reshape(-1)

    return residual(p), jax.jacfwd(residual)(p)


def rigid_uncertainty(arm: RigidArm, data: dict, fields: tuple, voltages: bool) -> Uncertainty:
    """Gauss-Newton report in the fitted fields at ``arm`` on the training ``data``."""
    n = arm.n_joints
    p = np.concatenate([np.asarray(getattr(arm, f), np.float64) for f in fields])
    residual, jac = rigid_jacobian(jnp.asarray(p, data["q"].dtype), data, fields, voltages)
    names = [f"{f}{j + 1}" for f in fields for j in range(n)]
    return gauss_newton(jac, residual, names, p, np.abs(p))


def rigid_base(arm: RigidArm, data: dict, voltages: bool) -> BaseParameters:
    """The base parameters of the training motion's regressor, with their values at ``arm``.
    The columns of the terms linear in the velocity take the matched velocity, as ``predict``
    does: the viscous friction's, and for voltages the back-EMF damping ``k_omega`` (added)."""
    q, v, a = data["q"], data["v"], data["a"]
    template = jax.tree_util.tree_map(lambda x: jnp.asarray(x, q.dtype), arm)
    y = np.array(regressor(template, q, v, a), np.float64)
    n = arm.n_joints
    names = standard_names(n)
    vel = np.asarray(data["w"], np.float64)
    per_joint = np.zeros((vel.shape[0], n, n))
    per_joint[:, np.arange(n), np.arange(n)] = vel  # joint j's velocity acts on joint j's row only
    per_joint = per_joint.reshape(-1, n)
    first = names.index("viscous1")
    y[:, first : first + n] = per_joint
    values = np.concatenate([np.asarray(x, np.float64) for x in standard_parts(arm)])
    if voltages:
        y = np.concatenate([y, per_joint], axis=1)
        names += [f"k_omega{j + 1}" for j in range(n)]
        values = np.concatenate([values, np.asarray(motor_gains(template, q.dtype)[1], np.float64)])
    return base_parameters(y, names, values, voltages=voltages)
