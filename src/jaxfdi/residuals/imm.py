"""The per-joint two-mode IMM bank (healthy / blocked) on the nominal joint servos, whose
statistic is the blocked-mode probability.

It runs, per joint, two mode-matched filters: healthy (the servo model) and blocked
(``theta_{n+1} = theta_n``, ``omega_{n+1} = 0``: ``plant_step`` at ``k = 1``), with a
symmetric Markov chain that switches mode with probability ``p_switch`` per sample. One
``imm_update`` is the standard cycle of ``filterpy.kalman.IMMEstimator`` (``predict(u)`` then
``update(y)``): mixing of the two posteriors with the weights ``omega_ij = M_ij mu_i / c_j``,
``c_j = sum_i mu_i M_ij``, the mode-matched predict and correct, mode probabilities
``mu_j ~ c_j N(nu_j; 0, S_j)`` (normalised in the log domain: no underflow in float32) and the
combined estimate (``imm_estimate``).

The filters' algebra is ``jaxfdi.residuals.kalman``'s. Everything is element-wise on per-joint
(J,) arrays, unbatched (``vmap`` for scenarios), and differentiable.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
from numpy.typing import ArrayLike

from jaxfdi._validation import as_float_array, check_range, is_concrete
from jaxfdi.core.observer import ObserverGains
from jaxfdi.fusion import Layout
from jaxfdi.plants import PlantModel
from jaxfdi.residuals.base import ResidualGenerator
from jaxfdi.residuals.kalman import LOG_TWO_PI, GaussianEstimate, check_initial, check_variances, correct, initial_estimate, predict_model


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ImmSettings(ResidualGenerator):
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

    name: ClassVar[str] = "imm"
    description: ClassVar[str] = "a per-joint healthy/blocked IMM bank: -log P(healthy)"
    threshold: ClassVar[tuple] = (6.0933, 6.0541, 5.9879)
    trainable: ClassVar[dict] = dict(q_theta="log", q_omega="log", r="log", q_omega_blocked="log", p_switch="logit")
    scalars: ClassVar[tuple] = ("p_switch",)

    @classmethod
    def default(cls, n_joints: int, encoder_noise: float = 2e-4) -> ImmSettings:
        """The healthy mode as the Kalman filter's default; the blocked mode as diffuse as the
        healthy one (at rest, ``u = 0``, the two predict the same and neither may gain); a rare
        switch keeps the prior healthy over a run."""
        full = lambda v: np.full(n_joints, v, np.float64)  # noqa: E731
        return cls(
            q_theta=full(1e-10),
            q_omega=full(1e-5),
            r=full(encoder_noise**2),
            p_switch=np.float64(1e-4),
            q_theta_blocked=full(1e-10),
            q_omega_blocked=full(1e-5),
        )

    def check(self, model: PlantModel, n_joints: int, dt: ArrayLike, all_encoders: bool) -> None:
        """Shapes, positive variances, ``p_switch`` in (0, 1), the order-2 servo model and every encoder."""
        super().check(model, n_joints, dt, all_encoders)
        check_imm(self)
        self.needs_servo2(model)
        self.needs_every_encoder(all_encoders)

    def init(self, model: PlantModel, consts: tuple, theta0: jax.Array) -> tuple[ImmState, jax.Array]:
        """Both modes at rest and the last command (0)."""
        return imm_init(self, theta0), jnp.zeros_like(theta0)

    def update(
        self, fdi: ObserverGains, consts: tuple, state: tuple[ImmState, jax.Array], y: jax.Array, u: jax.Array, dt: ArrayLike, layout: Layout | None = None
    ) -> tuple[tuple[ImmState, jax.Array], jax.Array]:
        """The bank's cycle: ``-log P(healthy) = softplus(log-odds) >= 0``, the evidence for the
        blocked mode, smooth (a floor at even odds would make the fault-free peaks tie at 0, with
        no gradient)."""
        post, _, log_odds = imm_update(self, consts, state[0], y, state[1])
        return (post, u), jax.nn.softplus(log_odds)

    def angle(self, state: tuple[ImmState, jax.Array]) -> jax.Array:
        """The combined estimate's angle."""
        return imm_estimate(state[0]).theta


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


def check_imm(settings: ImmSettings) -> None:
    """Checks concrete ``ImmSettings``: every variance finite and > 0, ``p_switch`` in (0, 1).
    Raises ``ValueError`` naming the field; traced settings are skipped."""
    values = {f.name: getattr(settings, f.name) for f in dataclasses.fields(settings)}
    if not is_concrete(*values.values()):
        return
    check_variances("ImmSettings", {k: v for k, v in values.items() if k != "p_switch"})
    p = as_float_array("ImmSettings.p_switch", settings.p_switch)
    check_range("ImmSettings.p_switch", p, 0.0, 1.0, lo_open=True, hi_open=True, unit="per sample")


def predict_blocked(est: GaussianEstimate, q_theta: jax.Array, q_omega: jax.Array) -> GaussianEstimate:
    """Blocked joint: ``x- = (theta, 0)``, ``P- = diag(P00 + q_theta, q_omega)``."""
    zero = jnp.zeros_like(est.omega)
    return GaussianEstimate(theta=est.theta, omega=zero, p00=est.p00 + q_theta, p01=zero, p11=zero + q_omega)


def imm_init(
    settings: ImmSettings, theta0: ArrayLike, var_theta: ArrayLike | None = None, var_omega: ArrayLike | None = None, p_blocked: ArrayLike | None = None
) -> ImmState:
    """Both modes at rest at ``theta0 (J,)`` rad with covariance ``diag(var_theta, var_omega)``
    (defaults: ``r`` and ``q_omega``); blocked-mode probability ``p_blocked`` (() or (J,),
    default ``p_switch``: healthy at the start)."""
    var_theta = settings.r if var_theta is None else var_theta
    var_omega = settings.q_omega if var_omega is None else var_omega
    check_initial(var_theta, var_omega)
    p_blocked = settings.p_switch if p_blocked is None else p_blocked
    if is_concrete(p_blocked):
        check_range("imm_init p_blocked", as_float_array("imm_init p_blocked", p_blocked), 0.0, 1.0)
    est = initial_estimate(theta0, var_theta, var_omega, jnp.asarray(settings.r))
    mu_b = jnp.zeros_like(est.theta) + jnp.asarray(p_blocked, est.theta.dtype)
    return ImmState(healthy=est, blocked=est, mu_healthy=1 - mu_b, mu_blocked=mu_b)


def mix(w0: jax.Array, e0: GaussianEstimate, w1: jax.Array, e1: GaussianEstimate) -> GaussianEstimate:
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
    return mix(state.mu_healthy, state.healthy, state.mu_blocked, state.blocked)


def log_likelihood(nu: jax.Array, s: jax.Array) -> jax.Array:
    """``log N(nu; 0, s)`` per joint: ``nu`` (J,) rad, ``s`` (J,) rad^2."""
    return -0.5 * (LOG_TWO_PI + jnp.log(s) + nu * nu / s)


def imm_update(settings: ImmSettings, coeffs: tuple, state: ImmState, y: jax.Array, u: jax.Array) -> tuple[ImmState, jax.Array, jax.Array]:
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
    start_h = mix(w_hh, state.healthy, w_bh, state.blocked)
    start_b = mix(w_hb, state.healthy, w_bb, state.blocked)
    # mode-matched filters
    prior_h = predict_model(coeffs, start_h, u, settings.q_theta, settings.q_omega)
    prior_b = predict_blocked(start_b, settings.q_theta_blocked, settings.q_omega_blocked)
    post_h, nu_h, s_h = correct(prior_h, y, settings.r)
    post_b, nu_b, s_b = correct(prior_b, y, settings.r)
    # mode probabilities mu_j ~ c_j N(nu_j; 0, S_j), normalised in the log domain
    d = (jnp.log(c_b) + log_likelihood(nu_b, s_b)) - (jnp.log(c_h) + log_likelihood(nu_h, s_h))
    mu_b = jax.nn.sigmoid(d)
    new = ImmState(healthy=post_h, blocked=post_b, mu_healthy=jax.nn.sigmoid(-d), mu_blocked=mu_b)
    return new, mu_b, d
