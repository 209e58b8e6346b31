"""The decoupled servo model fitted to recorded commands and angles: per joint the time constant
``tau`` (s), the gain ``K`` (rad/s/V) and optionally an input offset ``c`` (V) of
``theta' = omega``, ``omega' = (-omega + K (u + c)) / tau``, by gradients (optax) through the
simulator's own discretisation (the exact zero-order hold of ``jaxfdi.core.plant``, stepped by
its ``model_step``).

Multiple shooting, the initial state eliminated. The servo's angle integrates its velocity, so
an open-loop simulation from the recorded commands drifts without bound under any unmodelled
input (friction, a bias, gravity on a real arm): over a long recording the squared error is
dominated by the drift, not by ``tau`` and ``K``. The recordings are therefore cut into windows
of ``window`` samples; in each window the model runs from the recorded commands and its initial
angle and velocity are the least-squares best ones for that window (closed form: the response
is linear in them, a 2 x 2 solve per window and joint, differentiated through; variable
projection). Taking the first reading as the initial angle instead would put its encoder noise
into every sample of the window, correlated with the commands (which the controller computed
from that same reading): a bias. A one-step prediction would see ``tau`` and ``K`` only through
a derivative of the noisy angles. Windows of 0.25 s (default) span several time constants, so
each holds the whole step response to the command changes inside it, and are short enough that
a small unmodelled input changes the angle by less than the encoder noise in one.

The loss is the mean squared angle error over the recorded samples (the mask of a padded batch)
of the training recordings, minimised in ``(log tau, log K, c)`` (positivity by the log) with
L-BFGS (or Adam); the report adds the validation recordings' RMS error, the Gauss-Newton
standard errors and the identifiability (``jaxfdi.identify.stats``).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi._validation import as_float_array, check_dtype, check_positive, check_range
from jaxfdi.batching import Progress
from jaxfdi.core.plant import DEFAULT_GAIN, DEFAULT_TAU, JointModel, model_step, servo_zoh
from jaxfdi.data.recording import Recording, pad_recordings
from jaxfdi.identify.optimize import Minimum, minimize
from jaxfdi.identify.stats import Uncertainty, gauss_newton, split_recordings, take

DEFAULT_WINDOW = 0.25  # s, the shooting windows (module docstring)
MIN_SAMPLES = 4  # a window with fewer recorded samples is left out (its initial state takes 2)


def servo_coefficients(tau, gain, dt):
    """The exact ZOH of the servo as ``core.plant.split`` coefficients ``((a00, a01), (a10,
    a11)), (b0, b1)``, each the shape of ``tau, gain`` (s, rad/s/V) at sample time ``dt`` (s):
    the closed form of ``core.plant.servo_zoh``, written in jax so that it differentiates."""
    one_minus = -jnp.expm1(-dt / tau)  # 1 - exp(-dt / tau) without cancellation
    one, zero = jnp.ones_like(tau), jnp.zeros_like(tau)
    a = ((one, tau * one_minus), (zero, 1.0 - one_minus))
    return a, (gain * (dt - tau * one_minus), gain * one_minus)


def windows(rec: Recording, window: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A padded batch cut into windows of ``window`` samples: ``(y (W, H, J) rad, u (W, H, J)
    V, weight (W, H))``, ``W = B ceil(N / H)``; weight 1 on recorded samples of windows with
    at least ``MIN_SAMPLES`` of them, else 0 (the tail is padded with the last sample)."""
    y, u, mask = (np.asarray(x) for x in (rec.y, rec.u, rec.mask))
    b, n, j = y.shape
    count = -(-n // window)
    pad = count * window - n
    if pad:
        y, u, mask = (np.concatenate([x, np.repeat(x[:, -1:], pad, axis=1)], axis=1) for x in (y, u, mask))
        mask[:, n:] = False
    weight = mask.reshape(b * count, window).astype(np.float64)
    weight *= weight.sum(axis=1, keepdims=True) >= MIN_SAMPLES
    return y.reshape(b * count, window, j), u.reshape(b * count, window, j), weight


def responses(tau, gain, offset, u, dt):
    """Per window the angle driven by ``u + offset`` from rest at 0 and the angle of a unit
    initial velocity without input: ``(forced, free) (W, H, J)`` rad, sample 0 the initial
    state. ``tau, gain, offset (J,)``; ``u (W, H, J)`` V."""
    row = lambda v: jnp.reshape(v, (1, -1))  # (1, J): explicit broadcasting over windows
    coeffs = jax.tree_util.tree_map(row, servo_coefficients(tau, gain, dt))
    zero = jnp.zeros(u.shape[::2], u.dtype)

    def step(carry, u_n):
        forced, free = carry
        nxt = model_step(coeffs, forced, u_n + row(offset)), model_step(coeffs, free, zero)
        return nxt, (forced[0], free[0])

    start = ((zero, zero), (zero, jnp.ones_like(zero)))
    _, (forced, free) = jax.lax.scan(step, start, jnp.swapaxes(u, 0, 1))
    return jnp.swapaxes(forced, 0, 1), jnp.swapaxes(free, 0, 1)


def window_residuals(tau, gain, offset, y, u, weight, dt):
    """Weighted residuals ``sqrt(w) (y - y_hat) (W, H, J)`` rad, each window's initial angle and
    velocity the least-squares best (a 2 x 2 solve per window and joint)."""
    forced, free = responses(tau, gain, offset, u, dt)
    w = weight[..., None]
    e = y - forced
    s00, s01, s11 = (jnp.sum(w * x, axis=1) for x in (jnp.ones_like(free), free, free * free))
    r0, r1 = jnp.sum(w * e, axis=1), jnp.sum(w * free * e, axis=1)
    det = s00 * s11 - s01 * s01
    safe = jnp.where(det > 0, det, 1.0)  # windows without samples: no initial state, no weight
    angle0 = jnp.where(det > 0, (s11 * r0 - s01 * r1) / safe, 0.0)
    omega0 = jnp.where(det > 0, (s00 * r1 - s01 * r0) / safe, 0.0)
    return jnp.sqrt(w) * (e - angle0[:, None] - omega0[:, None] * free)


@functools.partial(jax.jit, static_argnames=("dt",))
def servo_rms(tau, gain, offset, y, u, weight, dt: float):
    """Per joint RMS angle error (J,) rad over the weighted samples (``window_residuals``)."""
    r = window_residuals(tau, gain, offset, y, u, weight, dt)
    return jnp.sqrt(jnp.sum(r * r, axis=(0, 1)) / jnp.maximum(jnp.sum(weight), 1.0))


@dataclasses.dataclass(frozen=True)
class ServoFit:
    """The identified servos (``J`` joints) and what the data say about them.

    Attributes:
      tau: (J,) s; gain: (J,) rad/s/V; offset: (J,) V (zeros when not fitted).
      dt: the sample time in s.
      window: the shooting windows, in samples.
      train_rms: (J,) rad, RMS angle error on the training recordings (windows).
      validation_rms: (J,) rad, the same on the validation recordings (nan without any).
      simulation_rms: (J,) rad, each validation recording simulated whole from its best
        initial state (no windows: the drift included; nan without validation recordings).
      uncertainty: Gauss-Newton standard errors and identifiability of ``tau1..tauJ,
        K1..KJ`` (and ``c1..cJ``) on the training recordings.
      minimum: the optimiser's record (evaluations, iterations, loss history).
      train, validation: the recordings' sources on each side of the split.
    """

    tau: np.ndarray
    gain: np.ndarray
    offset: np.ndarray
    dt: float
    window: int
    train_rms: np.ndarray
    validation_rms: np.ndarray
    simulation_rms: np.ndarray
    uncertainty: Uncertainty
    minimum: Minimum
    train: tuple
    validation: tuple

    def model(self) -> JointModel:
        """The identified servos discretised at ``dt`` (``core.plant.servo_zoh``): the
        observer's nominal model (``SimParams.observer.model``)."""
        return servo_zoh(self.tau, self.gain, self.dt)

    def as_dict(self) -> dict:
        """JSON-ready summary (units: s, rad/s/V, V, rad)."""
        lists = {k: np.asarray(getattr(self, k)).tolist() for k in ("tau", "gain", "offset", "train_rms", "validation_rms", "simulation_rms")}
        evals = dict(evals=self.minimum.evals, iterations=self.minimum.iterations, converged=self.minimum.converged, loss=self.minimum.loss)
        head = dict(plant="servo", dt=self.dt, window_samples=self.window, train=list(self.train), validation=list(self.validation))
        return head | lists | dict(uncertainty=self.uncertainty.as_dict(), optimizer=evals)


def unpack(z, n_joints: int):
    """``(tau, gain, offset)`` (J,) each from the unconstrained ``z = (log tau, log K[, c])``."""
    offset = z[2 * n_joints :] if z.shape[0] > 2 * n_joints else jnp.zeros(n_joints, z.dtype)
    return jnp.exp(z[:n_joints]), jnp.exp(z[n_joints : 2 * n_joints]), offset


def servo_residuals(z, data: dict):
    """The fit's residuals (W H J,): ``window_residuals`` of ``data`` (``y, u, weight`` windows,
    ``dt`` s) over the root of the weighted sample count times ``scale`` (the loss at the start)."""
    y = data["y"]
    tau, gain, offset = unpack(z, y.shape[-1])
    r = window_residuals(tau, gain, offset, y, data["u"], data["weight"], data["dt"])
    return r.reshape(-1) * jax.lax.rsqrt(jnp.maximum(jnp.sum(data["weight"]), 1.0) * data["scale"])


def servo_loss(z, data: dict):
    """The fit's loss: the mean squared angle error over the weighted samples, relative to the
    start's (the sum of squares of ``servo_residuals``)."""
    r = servo_residuals(z, data)
    return jnp.vdot(r, r)


def servo_data(rec: Recording, window: int, dtype) -> dict:
    """The loss's ``data`` of a padded batch: windows cast to ``dtype``, the start's scale 1."""
    y, u, w = windows(rec, window)
    cast = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    return dict(y=cast(y), u=cast(u), weight=cast(w), dt=cast(rec.dt), scale=cast(1.0))


def servo_batch(recordings) -> Recording:
    """One padded batch of recordings with commands in V (``ValueError`` otherwise)."""
    rec = recordings if isinstance(recordings, Recording) and np.ndim(recordings.t) == 2 else None
    if rec is None:
        rec = pad_recordings([recordings] if isinstance(recordings, Recording) else recordings)
    if rec.u is None:
        raise ValueError(f"{rec.source[0]}: the servo fit needs the commands u1..uJ in V; this recording has joint torques only (fit the rigid arm)")
    return rec


def start_values(n_joints: int, tau, gain) -> tuple[np.ndarray, np.ndarray]:
    """The fit's start (J,) each: ``tau``, ``gain`` checked (default the nominal servos for 3
    joints, 0.05 s and 1 rad/s/V for another count)."""
    defaults = (DEFAULT_TAU, DEFAULT_GAIN) if n_joints == len(DEFAULT_TAU) else (0.05, 1.0)
    out = []
    for name, value, default, unit in (("start tau", tau, defaults[0], "s"), ("start gain", gain, defaults[1], "rad/s per V")):
        v = as_float_array(name, np.broadcast_to(default if value is None else value, (n_joints,)))
        check_range(name, v, 0.0, None, lo_open=True, unit=unit)
        out.append(v)
    return out[0], out[1]


def pick_dtype(dtype):
    """``dtype`` checked; None: float64 where jax has it enabled, else float32."""
    if dtype is None:
        return jnp.float64 if jax.config.jax_enable_x64 else jnp.float32
    return check_dtype(dtype)


def fit_servo(
    recordings,
    *,
    window: float = DEFAULT_WINDOW,
    offset: bool = False,
    validation=0.25,
    tau=None,
    gain=None,
    method: str = "lbfgs",
    max_evals: int = 300,
    tol: float = 1e-10,
    learning_rate: float = 0.01,
    dtype=None,
    progress: Progress | None = None,
) -> ServoFit:
    """Identifies the servos of ``J`` joints from recordings of commands ``u`` (V) and encoder
    readings ``y`` (rad) (module docstring: the method).

    Args:
      recordings: a ``Recording``, a padded batch or a list of them (``jaxfdi.data``), with
        ``u``; one sample time.
      window: the shooting windows in s (rounded to samples, at least ``MIN_SAMPLES``); the
        recording's length for one open-loop simulation per recording.
      offset: also fit an input offset per joint (V).
      validation: the recordings held out (``stats.split_recordings``: a fraction, default
        the last quarter, or their indices).
      tau, gain: (J,) the start, s and rad/s/V (default the nominal servos).
      method: ``"lbfgs"`` or ``"adam"`` (optax), or ``"levenberg_marquardt"`` (the
        residuals' Jacobian by forward mode; ``identify.minimize``); max_evals: model evaluations at most; tol:
        relative loss decrease that ends the fit; learning_rate: Adam's step (log units).
      dtype: float32 or float64 (default: float64 where jax has it enabled).
      progress: ``progress(evals, max_evals, info)`` after each iteration.
    """
    rec = servo_batch(recordings)
    dtype, n_joints, dt = pick_dtype(dtype), rec.n_joints, rec.dt
    h = max(int(round(check_positive("window (s)", window) / dt)), MIN_SAMPLES)
    train, val = split_recordings(np.shape(rec.y)[0], validation)
    tau0, gain0 = start_values(n_joints, tau, gain)
    fit_data = servo_data(take(rec, train), h, dtype)
    z0 = jnp.asarray(np.concatenate([np.log(tau0), np.log(gain0)] + ([np.zeros(n_joints)] if offset else [])), dtype)
    fit_data["scale"] = jnp.maximum(servo_loss(z0, fit_data), jnp.finfo(dtype).tiny)  # the loss starts at 1
    best = minimize(
        servo_loss, z0, fit_data, method=method, residuals=servo_residuals, max_evals=max_evals, tol=tol, learning_rate=learning_rate, progress=progress
    )
    tau_hat, gain_hat, offset_hat = (np.asarray(v, np.float64) for v in unpack(jnp.asarray(best.x, dtype), n_joints))
    physical = (tau_hat, gain_hat, offset_hat)
    report = servo_uncertainty(physical, fit_data, offset)
    rms = lambda d: np.asarray(servo_rms(*(jnp.asarray(v, dtype) for v in physical), d["y"], d["u"], d["weight"], dt), np.float64)  # noqa: E731
    nan = np.full(n_joints, np.nan)
    if val.size:
        held = take(rec, val)
        val_rms, sim_rms = rms(servo_data(held, h, dtype)), rms(servo_data(held, np.shape(held.y)[1], dtype))
    else:
        val_rms = sim_rms = nan
    return ServoFit(
        tau=tau_hat,
        gain=gain_hat,
        offset=offset_hat,
        dt=dt,
        window=h,
        train_rms=rms(fit_data),
        validation_rms=val_rms,
        simulation_rms=sim_rms,
        uncertainty=report,
        minimum=best,
        train=tuple(rec.source[i] for i in train),
        validation=tuple(rec.source[i] for i in val),
    )


def physical_residuals(p, data: dict, offset: bool):
    """The weighted residuals (flat, rad) as a function of the physical parameters ``p = (tau1..J,
    K1..J[, c1..J])`` (s, rad/s/V, V)."""
    n_joints = data["y"].shape[-1]
    c = p[2 * n_joints :] if offset else jnp.zeros(n_joints, p.dtype)
    return window_residuals(p[:n_joints], p[n_joints : 2 * n_joints], c, data["y"], data["u"], data["weight"], data["dt"]).reshape(-1)


@functools.partial(jax.jit, static_argnames=("offset",))
def servo_jacobian(p, data: dict, offset: bool):
    """``(residuals (n,), their Jacobian (n, P))`` in the physical parameters, by forward mode."""
    return physical_residuals(p, data, offset), jax.jacfwd(physical_residuals)(p, data, offset)


def servo_uncertainty(physical: tuple, data: dict, offset: bool) -> Uncertainty:
    """Gauss-Newton report at the fit ``(tau, gain, offset)`` on the training ``data``."""
    n_joints = physical[0].shape[0]
    p = jnp.asarray(np.concatenate(physical if offset else physical[:2]), data["y"].dtype)
    residual, jac = servo_jacobian(p, data, offset)
    names = [f"tau{j + 1}" for j in range(n_joints)] + [f"K{j + 1}" for j in range(n_joints)] + ([f"c{j + 1}" for j in range(n_joints)] if offset else [])
    scale = np.concatenate([physical[0], physical[1]] + ([np.ones(n_joints)] if offset else []))
    active = int(np.sum(np.asarray(data["weight"]).sum(axis=1) > 0))
    return gauss_newton(jac, residual, names, np.asarray(p, np.float64), scale, nuisance=2 * active * n_joints)
