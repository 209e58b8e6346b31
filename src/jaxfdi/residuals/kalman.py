"""Kalman residual generator on the nominal joint servos: a per-joint Kalman filter with a
windowed chi-square statistic on its innovations, and the Gaussian algebra the IMM bank
(``jaxfdi.residuals.imm``) shares with it.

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

Everything is element-wise on per-joint (J,) arrays (the 2x2 algebra written out), unbatched
(``vmap`` for scenarios), and differentiable.
"""

from __future__ import annotations

import dataclasses
import math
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

LOG_TWO_PI = math.log(2.0 * math.pi)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class KalmanSettings(ResidualGenerator):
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

    name: ClassVar[str] = "kalman"
    description: ClassVar[str] = "a per-joint Kalman filter on the nominal servos: the windowed normalised innovation (1 when healthy)"
    threshold: ClassVar[tuple] = (6.457, 7.9345, 9.9535)
    trainable: ClassVar[dict] = dict(q_theta="log", q_omega="log", r="log", forget="logit")
    scalars: ClassVar[tuple] = ("forget",)

    @classmethod
    def default(cls, n_joints: int, encoder_noise: float = 2e-4) -> KalmanSettings:
        """The measurement variance is the encoder noise squared; the process noise on the
        velocity covers the 5 % plant mismatch (an input error of about 0.05 ``|u|`` moves the
        velocity by ``b1 * 0.05 |u|``, a few mrad/s per sample); the window ``1 / (1 - forget)``
        trades lag against noise."""
        full = lambda v: np.full(n_joints, v, np.float64)  # noqa: E731
        return cls(q_theta=full(1e-10), q_omega=full(1e-5), r=full(encoder_noise**2), forget=np.float64(0.98))

    def check(self, model: PlantModel, n_joints: int, dt: ArrayLike, all_encoders: bool) -> None:
        """Shapes, positive definite covariances, ``forget`` in (0, 1), the order-2 servo model
        and every encoder."""
        super().check(model, n_joints, dt, all_encoders)
        check_kalman(self)
        self.needs_servo2(model)
        self.needs_every_encoder(all_encoders)

    def init(self, model: PlantModel, consts: tuple, theta0: jax.Array) -> tuple[KalmanState, jax.Array]:
        """The posterior at rest and the last command (0)."""
        return kalman_init(self, theta0), jnp.zeros_like(theta0)

    def update(
        self, fdi: ObserverGains, consts: tuple, state: tuple[KalmanState, jax.Array], y: jax.Array, u: jax.Array, dt: ArrayLike, layout: Layout | None = None
    ) -> tuple[tuple[KalmanState, jax.Array], jax.Array]:
        """The filter corrected with ``y_n`` after predicting with ``u_{n-1}``: the statistic ``s_n``."""
        post, _, stat = kalman_update(self, consts, state[0], y, state[1])
        return (post, u), stat

    def angle(self, state: tuple[KalmanState, jax.Array]) -> jax.Array:
        """The posterior angle."""
        return state[0].theta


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


# ----------------------------------------------------------------------------- validation


def check_variances(owner: str, fields: dict) -> None:
    """Every variance finite and > 0, all of one per-joint shape (``ValueError`` naming the field)."""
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
    check_variances("KalmanSettings", {"q_theta": settings.q_theta, "q_omega": settings.q_omega, "r": settings.r})
    forget = as_float_array("KalmanSettings.forget", settings.forget)
    check_range("KalmanSettings.forget", forget, 0.0, 1.0, lo_open=True, hi_open=True)


def check_initial(var_theta: ArrayLike, var_omega: ArrayLike) -> None:
    """Concrete initial variances finite and > 0."""
    if is_concrete(var_theta, var_omega):
        check_variances("initial covariance", {"var_theta": var_theta, "var_omega": var_omega})


# ----------------------------------------------------------------------------- one filter


def predict_model(coeffs: tuple, est: GaussianEstimate, u: jax.Array, q_theta: jax.Array, q_omega: jax.Array) -> GaussianEstimate:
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


def correct(est: GaussianEstimate, y: jax.Array, r: jax.Array) -> tuple[GaussianEstimate, jax.Array, jax.Array]:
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


def initial_estimate(theta0: ArrayLike, var_theta: ArrayLike, var_omega: ArrayLike, like: jax.Array) -> GaussianEstimate:
    """At rest at ``theta0 (J,)`` rad: mean ``(theta0, 0)``, covariance ``diag(var_theta, var_omega)``, in the dtype of ``like``."""
    theta0 = jnp.asarray(theta0, like.dtype)
    zero = jnp.zeros_like(theta0)
    var_theta, var_omega = jnp.asarray(var_theta, like.dtype), jnp.asarray(var_omega, like.dtype)
    return GaussianEstimate(theta=theta0, omega=zero, p00=zero + var_theta, p01=zero, p11=zero + var_omega)


def kalman_init(settings: KalmanSettings, theta0: ArrayLike, var_theta: ArrayLike | None = None, var_omega: ArrayLike | None = None) -> KalmanState:
    """Filter at rest at the angles ``theta0 (J,)`` rad: mean ``(theta0, 0)``, covariance
    ``diag(var_theta, var_omega)`` (defaults: ``r`` and ``q_omega``), statistic 1 (its healthy mean)."""
    var_theta = settings.r if var_theta is None else var_theta
    var_omega = settings.q_omega if var_omega is None else var_omega
    check_initial(var_theta, var_omega)
    est = initial_estimate(theta0, var_theta, var_omega, jnp.asarray(settings.r))
    return KalmanState(est.theta, est.omega, est.p00, est.p01, est.p11, jnp.ones_like(est.theta))


def kalman_update(settings: KalmanSettings, coeffs: tuple, state: KalmanState, y: jax.Array, u: jax.Array) -> tuple[KalmanState, jax.Array, jax.Array]:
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
    prior = predict_model(coeffs, prior, u, settings.q_theta, settings.q_omega)
    post, nu, s = correct(prior, y, settings.r)
    stat = settings.forget * state.stat + (1 - settings.forget) * nu * nu / s
    return KalmanState(post.theta, post.omega, post.p00, post.p01, post.p11, stat), nu, stat
