"""Kalman residual generators on the nominal joint servos: a per-joint Kalman filter with a
windowed chi-square statistic on its innovations, and a per-joint two-mode IMM bank
(healthy / blocked) whose statistic is the blocked-mode probability.

Each joint ``j`` is the discrete model of ``jaxfdi.core.plant`` (state ``x = (theta, omega)``
in (rad, rad/s), input ``u`` in V) with process noise ``w ~ N(0, diag(q_theta, q_omega))``
and a measured angle ``y = theta + v``, ``v ~ N(0, r)``:

    x_{n+1} = a x_n + b u_n + w_n,        y_n = theta_n + v_n.

One call of ``kalman_update(settings, coeffs, state, y, u)`` takes the posterior at sample
``n - 1``, predicts with the command ``u = u_{n-1}`` held over the sample and corrects with
``y = y_n``: in the simulator's step it is called once ``y_{n+1}`` is measured, with ``u_n``.
The correction is the Joseph form ``P+ = (I - K H) P- (I - K H)' + K r K'`` (``H = (1, 0)``),
which keeps ``P`` symmetric positive semidefinite in float32. The innovation
``nu = y - theta-`` has variance ``S = P-_00 + r``; the statistic
``s_n = forget s_{n-1} + (1 - forget) nu^2 / S`` (a chi-square with one degree of freedom
averaged over about ``(1 + forget) / (1 - forget)`` samples) has mean 1 on a healthy joint.

The IMM bank runs, per joint, two mode-matched filters: healthy (the servo model) and blocked
(``theta_{n+1} = theta_n``, ``omega_{n+1} = 0``: ``plant_step`` at ``k = 1``), with a
symmetric Markov chain that switches mode with probability ``p_switch`` per sample. One
``imm_update`` is the standard cycle of ``filterpy.kalman.IMMEstimator`` (``predict(u)`` then
``update(y)``): mixing of the two posteriors with the weights ``omega_ij = M_ij mu_i / c_j``,
``c_j = sum_i mu_i M_ij``, the mode-matched predict and correct, mode probabilities
``mu_j ~ c_j N(nu_j; 0, S_j)`` (normalised in the log domain: no underflow in float32) and the
combined estimate (``imm_estimate``).

Everything is element-wise on per-joint (J,) arrays (the 2x2 algebra written out), unbatched
(``vmap`` for scenarios), and differentiable.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi._validation import as_float_array, check_range, is_concrete

LOG_TWO_PI = math.log(2.0 * math.pi)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class KalmanSettings:
    """Noise model of the per-joint Kalman filter and its statistic's forgetting.

    Attributes:
      q_theta: (J,) process noise variance of the angle per sample, rad^2, > 0.
      q_omega: (J,) process noise variance of the velocity per sample, (rad/s)^2, > 0.
      r: (J,) measurement noise variance of the angle, rad^2, > 0.
      forget: () forgetting factor of the innovation statistic, in (0, 1).
    """

    q_theta: jax.Array
    q_omega: jax.Array
    r: jax.Array
    forget: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class GaussianEstimate:
    """Mean and covariance of the state ``(theta, omega)`` of every joint (all (J,)).

    Attributes:
      theta: angle mean in rad; omega: velocity mean in rad/s.
      p00: angle variance in rad^2; p01: covariance in rad^2/s; p11: velocity variance in (rad/s)^2.
    """

    theta: jax.Array
    omega: jax.Array
    p00: jax.Array
    p01: jax.Array
    p11: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class KalmanState:
    """Posterior of the per-joint Kalman filter and the innovation statistic (all (J,)).

    Attributes:
      theta, omega: posterior mean (rad, rad/s).
      p00, p01, p11: posterior covariance entries (see ``GaussianEstimate``).
      stat: the windowed normalised innovation ``s`` (dimensionless; 1 on average when healthy).
    """

    theta: jax.Array
    omega: jax.Array
    p00: jax.Array
    p01: jax.Array
    p11: jax.Array
    stat: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ImmSettings:
    """Noise models of the two modes of the per-joint IMM bank and their Markov chain.

    Attributes:
      q_theta, q_omega: (J,) process noise variances of the healthy mode (rad^2, (rad/s)^2), > 0.
      r: (J,) measurement noise variance of the angle, rad^2, > 0.
      p_switch: () probability of a mode switch per sample, in (0, 1).
      q_theta_blocked, q_omega_blocked: (J,) process noise variances of the blocked mode, > 0.
    """

    q_theta: jax.Array
    q_omega: jax.Array
    r: jax.Array
    p_switch: jax.Array
    q_theta_blocked: jax.Array
    q_omega_blocked: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ImmState:
    """Posterior of the IMM bank per joint.

    Attributes:
      healthy, blocked: the mode-matched posteriors (``GaussianEstimate``, all (J,)).
      mu_healthy, mu_blocked: (J,) mode probabilities (they sum to 1; both kept so that a
        probability near 1 keeps its complement's precision).
    """

    healthy: GaussianEstimate
    blocked: GaussianEstimate
    mu_healthy: jax.Array
    mu_blocked: jax.Array


# ----------------------------------------------------------------------------- validation


def _check_variances(owner: str, fields: dict) -> None:
    arrays = {}
    for name, value in fields.items():
        arr = as_float_array(f"{owner}.{name}", value)
        check_range(f"{owner}.{name}", arr, 0.0, None, lo_open=True, unit="(variance)")
        arrays[name] = arr
    try:
        np.broadcast_shapes(*(a.shape for a in arrays.values()))
    except ValueError as exc:
        shapes = ", ".join(f"{k} {a.shape}" for k, a in arrays.items())
        raise ValueError(f"{owner} variances must share one per-joint shape (J,): {shapes}") from exc


def check_kalman(settings: KalmanSettings) -> None:
    """Checks concrete ``KalmanSettings``: every variance finite and > 0 (``Q`` and ``r``
    positive definite), ``forget`` in (0, 1). Raises ``ValueError`` naming the field; traced
    settings are skipped."""
    if not is_concrete(settings.q_theta, settings.q_omega, settings.r, settings.forget):
        return
    _check_variances("KalmanSettings", {"q_theta": settings.q_theta, "q_omega": settings.q_omega, "r": settings.r})
    forget = as_float_array("KalmanSettings.forget", settings.forget)
    check_range("KalmanSettings.forget", forget, 0.0, 1.0, lo_open=True, hi_open=True)


def check_imm(settings: ImmSettings) -> None:
    """Checks concrete ``ImmSettings``: every variance finite and > 0, ``p_switch`` in (0, 1).
    Raises ``ValueError`` naming the field; traced settings are skipped."""
    values = {f.name: getattr(settings, f.name) for f in dataclasses.fields(settings)}
    if not is_concrete(*values.values()):
        return
    _check_variances("ImmSettings", {k: v for k, v in values.items() if k != "p_switch"})
    p = as_float_array("ImmSettings.p_switch", settings.p_switch)
    check_range("ImmSettings.p_switch", p, 0.0, 1.0, lo_open=True, hi_open=True, unit="per sample")


# ----------------------------------------------------------------------------- one filter


def _predict_model(coeffs, est: GaussianEstimate, u, q_theta, q_omega) -> GaussianEstimate:
    """``x- = a x + b u``, ``P- = a P a' + diag(q_theta, q_omega)``, written out per joint."""
    (a00, a01), (a10, a11) = coeffs[0]
    b0, b1 = coeffs[1]
    p00, p01, p11 = est.p00, est.p01, est.p11
    return GaussianEstimate(
        theta=a00 * est.theta + a01 * est.omega + b0 * u,
        omega=a10 * est.theta + a11 * est.omega + b1 * u,
        p00=a00 * a00 * p00 + 2 * a00 * a01 * p01 + a01 * a01 * p11 + q_theta,
        p01=a00 * a10 * p00 + (a00 * a11 + a01 * a10) * p01 + a01 * a11 * p11,
        p11=a10 * a10 * p00 + 2 * a10 * a11 * p01 + a11 * a11 * p11 + q_omega,
    )


def _predict_blocked(est: GaussianEstimate, q_theta, q_omega) -> GaussianEstimate:
    """Blocked joint: ``x- = (theta, 0)``, ``P- = diag(P00 + q_theta, q_omega)``."""
    zero = jnp.zeros_like(est.omega)
    return GaussianEstimate(theta=est.theta, omega=zero, p00=est.p00 + q_theta, p01=zero, p11=zero + q_omega)


def _correct(est: GaussianEstimate, y, r):
    """Measurement update with ``y = theta + v`` (Joseph form): ``(posterior, nu, S)``."""
    nu = y - est.theta
    s = est.p00 + r
    k0 = est.p00 / s
    k1 = est.p01 / s
    g = 1 - k0  # I - K H = [[g, 0], [-k1, 1]]
    post = GaussianEstimate(
        theta=est.theta + k0 * nu,
        omega=est.omega + k1 * nu,
        p00=g * g * est.p00 + k0 * k0 * r,
        p01=g * (est.p01 - k1 * est.p00) + k0 * k1 * r,
        p11=est.p11 - 2 * k1 * est.p01 + k1 * k1 * est.p00 + k1 * k1 * r,
    )
    return post, nu, s


def _initial(theta0, var_theta, var_omega, like) -> GaussianEstimate:
    theta0 = jnp.asarray(theta0, like.dtype)
    zero = jnp.zeros_like(theta0)
    var_theta, var_omega = jnp.asarray(var_theta, like.dtype), jnp.asarray(var_omega, like.dtype)
    return GaussianEstimate(theta=theta0, omega=zero, p00=zero + var_theta, p01=zero, p11=zero + var_omega)


def _check_initial(var_theta, var_omega) -> None:
    if is_concrete(var_theta, var_omega):
        _check_variances("initial covariance", {"var_theta": var_theta, "var_omega": var_omega})


def kalman_init(settings: KalmanSettings, theta0, var_theta=None, var_omega=None) -> KalmanState:
    """Filter at rest at the angles ``theta0 (J,)`` rad: mean ``(theta0, 0)``, covariance
    ``diag(var_theta, var_omega)`` (defaults: ``r`` and ``q_omega``), statistic 1 (its healthy mean)."""
    var_theta = settings.r if var_theta is None else var_theta
    var_omega = settings.q_omega if var_omega is None else var_omega
    _check_initial(var_theta, var_omega)
    est = _initial(theta0, var_theta, var_omega, jnp.asarray(settings.r))
    return KalmanState(est.theta, est.omega, est.p00, est.p01, est.p11, jnp.ones_like(est.theta))


def kalman_update(settings: KalmanSettings, coeffs, state: KalmanState, y, u):
    """One sample of the per-joint Kalman filter.

    Args:
      settings: ``KalmanSettings``.
      coeffs: ``jaxfdi.core.plant.split(model)`` of the nominal model (order 2; each (J,)).
      state: the posterior at sample ``n - 1``.
      y: (J,) measured angles ``y_n`` in rad.
      u: (J,) commands ``u_{n-1}`` in V, held over the sample.
    Returns:
      ``(state, nu, s)``: the posterior at ``n``, the innovation ``nu = y_n - theta-_n`` (J,) in
      rad, and the windowed normalised statistic ``s_n`` (J,), dimensionless.
    """
    prior = GaussianEstimate(state.theta, state.omega, state.p00, state.p01, state.p11)
    prior = _predict_model(coeffs, prior, u, settings.q_theta, settings.q_omega)
    post, nu, s = _correct(prior, y, settings.r)
    stat = settings.forget * state.stat + (1 - settings.forget) * nu * nu / s
    return KalmanState(post.theta, post.omega, post.p00, post.p01, post.p11, stat), nu, stat


# ----------------------------------------------------------------------------- IMM bank


def imm_init(settings: ImmSettings, theta0, var_theta=None, var_omega=None, p_blocked=None) -> ImmState:
    """Both modes at rest at ``theta0 (J,)`` rad with covariance ``diag(var_theta, var_omega)``
    (defaults: ``r`` and ``q_omega``); blocked-mode probability ``p_blocked`` (() or (J,),
    default ``p_switch``: healthy at the start)."""
    var_theta = settings.r if var_theta is None else var_theta
    var_omega = settings.q_omega if var_omega is None else var_omega
    _check_initial(var_theta, var_omega)
    p_blocked = settings.p_switch if p_blocked is None else p_blocked
    if is_concrete(p_blocked):
        check_range("imm_init p_blocked", as_float_array("imm_init p_blocked", p_blocked), 0.0, 1.0)
    est = _initial(theta0, var_theta, var_omega, jnp.asarray(settings.r))
    mu_b = jnp.zeros_like(est.theta) + jnp.asarray(p_blocked, est.theta.dtype)
    return ImmState(healthy=est, blocked=est, mu_healthy=1 - mu_b, mu_blocked=mu_b)


def _mix(w0, e0: GaussianEstimate, w1, e1: GaussianEstimate) -> GaussianEstimate:
    """Moment match of ``w0 N(e0) + w1 N(e1)`` (``w0 + w1 = 1``)."""
    theta = w0 * e0.theta + w1 * e1.theta
    omega = w0 * e0.omega + w1 * e1.omega
    d0t, d0o = e0.theta - theta, e0.omega - omega
    d1t, d1o = e1.theta - theta, e1.omega - omega
    return GaussianEstimate(
        theta=theta,
        omega=omega,
        p00=w0 * (e0.p00 + d0t * d0t) + w1 * (e1.p00 + d1t * d1t),
        p01=w0 * (e0.p01 + d0t * d0o) + w1 * (e1.p01 + d1t * d1o),
        p11=w0 * (e0.p11 + d0o * d0o) + w1 * (e1.p11 + d1o * d1o),
    )


def imm_estimate(state: ImmState) -> GaussianEstimate:
    """Combined estimate of the bank: the moment match of the modes weighted by their probabilities."""
    return _mix(state.mu_healthy, state.healthy, state.mu_blocked, state.blocked)


def _log_likelihood(nu, s):
    return -0.5 * (LOG_TWO_PI + jnp.log(s) + nu * nu / s)


def imm_update(settings: ImmSettings, coeffs, state: ImmState, y, u):
    """One sample of the per-joint IMM bank (interaction, mode-matched filters, mode
    probabilities, as ``filterpy``'s ``IMMEstimator.predict(u)`` then ``update(y)``).

    Args:
      settings: ``ImmSettings``.
      coeffs: ``jaxfdi.core.plant.split(model)`` of the nominal (healthy) model (each (J,)).
      state: the bank's posterior at sample ``n - 1``.
      y: (J,) measured angles ``y_n`` in rad.
      u: (J,) commands ``u_{n-1}`` in V, held over the sample.
    Returns:
      ``(state, p_blocked, log_odds)``: the posterior at ``n``, the blocked-mode probability
      (J,) and its log-odds ``log(p_blocked / (1 - p_blocked))`` (J,), the same statistic on a
      scale that does not saturate near 1 in float32.
    """
    p = settings.p_switch
    mu_h, mu_b = state.mu_healthy, state.mu_blocked
    # interaction: c_j = sum_i mu_i M_ij, M = [[1 - p, p], [p, 1 - p]] (0: healthy, 1: blocked)
    c_h = (1 - p) * mu_h + p * mu_b
    c_b = p * mu_h + (1 - p) * mu_b
    w_hh, w_bh = (1 - p) * mu_h / c_h, p * mu_b / c_h  # omega_ij: from mode i into mode j
    w_hb, w_bb = p * mu_h / c_b, (1 - p) * mu_b / c_b
    start_h = _mix(w_hh, state.healthy, w_bh, state.blocked)
    start_b = _mix(w_hb, state.healthy, w_bb, state.blocked)
    # mode-matched filters
    prior_h = _predict_model(coeffs, start_h, u, settings.q_theta, settings.q_omega)
    prior_b = _predict_blocked(start_b, settings.q_theta_blocked, settings.q_omega_blocked)
    post_h, nu_h, s_h = _correct(prior_h, y, settings.r)
    post_b, nu_b, s_b = _correct(prior_b, y, settings.r)
    # mode probabilities mu_j ~ c_j N(nu_j; 0, S_j), normalised in the log domain
    d = (jnp.log(c_b) + _log_likelihood(nu_b, s_b)) - (jnp.log(c_h) + _log_likelihood(nu_h, s_h))
    mu_b = jax.nn.sigmoid(d)
    new = ImmState(healthy=post_h, blocked=post_b, mu_healthy=jax.nn.sigmoid(-d), mu_blocked=mu_b)
    return new, mu_b, d
