"""A torque residual for the coupled arm with a state-dependent threshold: the generalized
momentum observer, smoothed, and a bound on its healthy value from the model uncertainty along
the motion, evaluated on a tracking filter's velocity and acceleration.

Why. On the coupled arm a blocked joint is a brake: the brake's torque appears on its own joint
of the momentum residual ``r`` (``jaxfdi.residuals.momentum``), which is the structured residual
an isolation needs (the model-following observer's ``x_c1`` fires on the other joints too, whose
dynamics the lock changes). What hides the brake is the healthy residual: with a relative
mismatch ``delta`` of masses, centres of mass, inertias, friction and motors, a healthy joint
reads about the filtered ``delta`` of the torques the model computes along the motion (the
inertial ``M a``, the velocity terms ``C omega`` plus viscous friction and the motors' back-EMF
damping ``k_w omega``, gravity ``g`` and Coulomb friction), plus the motor's ``delta k_u u``. A fixed threshold must cover the largest of these
over every motion: gravity alone makes it large. This generator bounds them sample by sample:

    b_n = c_a sum_k |M_jk(theta) a_k| + c_v (|(C(theta, omega) omega)_j| + |(viscous_j + k_w,j) omega_j|)
          + c_g |g_j(theta)| + c_c coulomb_j |tanh(omega_j / width_j)|        (N m)

at the filter's state (every term on its own: the mismatches of the links and of the motors are
independent, and a signed sum such as a link's centrifugal torque against its motor's back-EMF
damping would cancel where their errors do not; the triangle bound cut the largest healthy peak
of joint 3 in 1024 fault-free runs from 0.33 to 0.19 V), filtered by the residual's own first-order lag (pole ``1 - k_o dt``), in
V (divided by ``k_u``); the detector's statistic is ``|r| - a e - bound`` (``a e``: the command
term, ``DetectorSettings.effort_gain``). The coefficients ``c`` (per joint, dimensionless:
the relative model uncertainty of each torque) are tuned with the rest.

Velocity. The momentum observer keeps the encoder difference ``(y_n - y_{n-1}) / dt``: any lag
there would leak a locked joint's stop into the others' momenta (``p_i`` holds ``M_ij omega_j``)
and break the residual's structure. Its noise (``sqrt(2) sigma_e / dt``, 0.28 rad/s at 0.2 mrad
and 1 ms, times ``k_o M``) is taken out of the residual by a first-order smoothing (pole
``smoothing`` per joint, signed, so ``k_hat`` keeps its meaning). The bound needs a smooth
velocity and an acceleration, which the encoder's second difference is not: a per-joint
alpha-beta tracking filter (``theta^- = theta + dt omega``, ``theta = theta^- + alpha nu``,
``omega = omega + beta nu / dt`` with the innovation ``nu = y - theta^-`` and Kalata's
steady-state ``beta = alpha^2 / (2 - alpha)``) trades that noise against lag with one number
``alpha`` in (0, 1) per joint; its velocity difference is the acceleration estimate ``a``. The
bound is smoothed like the residual.

Functions are pure and unbatched (``(J,)`` arrays per joint; ``vmap`` over scenarios) and
differentiable in every setting.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi._validation import as_float_array, check_range, is_concrete
from jaxfdi.dynamics import RigidArm, bias, mass_matrix
from jaxfdi.fusion import DIRECT, Layout
from jaxfdi.plants import PlantModel, plant_kind
from jaxfdi.residuals.base import ResidualGenerator
from jaxfdi.residuals.momentum import MomentumSettings, MomentumState, check_momentum, momentum_init, momentum_update, voltage_gain


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class TorqueState:
    """State of the torque residual at sample ``n`` (all (J,)).

    Attributes:
      momentum: the momentum observer's state.
      y: the last reading (rad).
      theta, omega: the tracking filter's angle (rad) and velocity (rad/s).
      residual: the smoothed residual in N m.
      bound: the filtered uncertainty bound in N m.
    """

    momentum: MomentumState
    y: jax.Array
    theta: jax.Array
    omega: jax.Array
    residual: jax.Array
    bound: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class TorqueSettings(ResidualGenerator):
    """The torque residual's settings (every field (J,), one per joint).

    Attributes:
      k_o: momentum observer gains ``K_O`` in 1/s (``0 < k_o dt < 2``).
      smoothing: pole of the residual's first-order smoothing per sample, in [0, 1) (0: none).
      alpha: the tracking filter's position gain in (0, 1) (1: the raw encoder difference).
      acc_margin: ``c_a``, relative uncertainty of the inertial torque ``M a``, >= 0.
      vel_margin: ``c_v``, of the velocity torques ``C omega + (viscous + k_w) omega`` (``k_w``
        the back-EMF damping), >= 0.
      gravity_margin: ``c_g``, of the gravity torque, >= 0.
      coulomb_margin: ``c_c``, of the Coulomb friction, >= 0.
    """

    k_o: jax.Array
    smoothing: jax.Array
    alpha: jax.Array
    acc_margin: jax.Array
    vel_margin: jax.Array
    gravity_margin: jax.Array
    coulomb_margin: jax.Array

    name: ClassVar[str] = "torque"
    description: ClassVar[str] = "the momentum observer on a tracking-filter velocity with a state-dependent threshold (coupled arm; V)"
    offset_estimate: ClassVar[bool] = True
    has_margin: ClassVar[bool] = True
    default_model: ClassVar[str] = "rigid"
    # the largest healthy window peak of 8192 fault-free coupled-arm runs at the defaults
    # (experiments/coupled_tuning.py, its calibration batch; checked on its held-out batch)
    threshold: ClassVar[tuple] = (0.099, 0.1441, 0.3023)
    effort_gain: ClassVar[tuple] = (0.08, 0.08, 0.08)
    trainable: ClassVar[dict] = dict(
        k_o="logit_dt", smoothing="logit", alpha="logit", acc_margin="log", vel_margin="log", gravity_margin="log", coulomb_margin="log", effort_gain="logit"
    )

    @classmethod
    def default(cls, n_joints: int, encoder_noise: float = 2e-4) -> TorqueSettings:
        """``K_O = 50 /s``, smoothing over about 10 samples, ``alpha = 0.3``, and the margins of
        a 5 % mismatch with room for the filter's lag (``c = 0.08``; Coulomb friction
        ``c_c = 0.3``: its tanh switches faster than the residual follows)."""
        full = lambda v: np.full(n_joints, v, np.float64)  # noqa: E731
        return cls(
            k_o=full(50.0),
            smoothing=full(0.9),
            alpha=full(0.3),
            acc_margin=full(0.08),
            vel_margin=full(0.08),
            gravity_margin=full(0.08),
            coulomb_margin=full(0.3),
        )

    def check(self, model: PlantModel, n_joints: int, dt, all_encoders: bool) -> None:
        """Shapes, a stable residual, ``alpha`` in (0, 1), margins >= 0, the rigid model, every encoder."""
        super().check(model, n_joints, dt, all_encoders)
        check_momentum(MomentumSettings(self.k_o), float(as_float_array("params.dt", dt, ())))
        if is_concrete(self.alpha):
            check_range("params.generator.alpha", as_float_array("params.generator.alpha", self.alpha), 0.0, 1.0, lo_open=True, hi_open=True)
        if is_concrete(self.smoothing):
            check_range("params.generator.smoothing", as_float_array("params.generator.smoothing", self.smoothing), 0.0, 1.0, hi_open=True)
        for name in ("acc_margin", "vel_margin", "gravity_margin", "coulomb_margin"):
            if is_concrete(getattr(self, name)):
                check_range(f"params.generator.{name}", as_float_array(f"params.generator.{name}", getattr(self, name)), 0.0, None)
        if plant_kind(model) != "rigid":
            raise ValueError(f"generator {self.name!r} needs the rigid model (default_params(model='rigid')): it bounds the coupled arm's torques")
        self.needs_every_encoder(all_encoders)

    def init(self, model: PlantModel, consts, theta0: jax.Array) -> TorqueState:
        """At rest at ``theta0``: the filter at ``(theta0, 0)``, the momentum observer, the residual and the bound at 0."""
        zeros = jnp.zeros_like(theta0)
        return TorqueState(momentum_init(consts, MomentumSettings(self.k_o), theta0, zeros), theta0, theta0, zeros, zeros, zeros)

    def update(self, fdi, consts: RigidArm, state: TorqueState, y: jax.Array, u: jax.Array, dt, layout: Layout = DIRECT):
        """The momentum residual on the encoder difference, smoothed; the filter corrected with
        ``y_n`` and the bound advanced at its state.

        Returns ``(state_next, r_n (J,))``, ``r_n`` in V (the smoothed torque over ``k_u``).
        """
        inner, r = momentum_update(consts, MomentumSettings(self.k_o), state.momentum, y, (y - state.y) / dt, u, dt, layout)
        residual = self.smoothing * state.residual + (1 - self.smoothing) * r
        theta, omega = tracking_filter(self.alpha, state.theta, state.omega, y, dt)
        b = torque_bound(self, consts, theta, omega, (omega - state.omega) / dt)
        lagged = state.bound + self.k_o * dt * (b - state.bound)  # the residual's own lag, then its smoothing
        bound = self.smoothing * state.bound + (1 - self.smoothing) * lagged
        return TorqueState(inner, y, theta, omega, residual, bound), residual / voltage_gain(consts, r.dtype)

    def angle(self, state: TorqueState) -> jax.Array:
        """The tracking filter's angle."""
        return state.theta

    def margin(self, fdi, consts: RigidArm, state: TorqueState) -> jax.Array:
        """The state-dependent part of the threshold, ``bound / k_u`` (J,) in V."""
        return state.bound / voltage_gain(consts, state.bound.dtype)


def tracking_filter(alpha, theta, omega, y, dt) -> tuple[jax.Array, jax.Array]:
    """One alpha-beta step per joint: ``(theta, omega)`` corrected with the reading ``y (J,)``
    rad (``beta = alpha^2 / (2 - alpha)``)."""
    predicted = theta + dt * omega
    nu = y - predicted
    beta = alpha * alpha / (2 - alpha)
    return predicted + alpha * nu, omega + (beta / dt) * nu


def torque_bound(settings: TorqueSettings, rigid: RigidArm, theta, omega, acc) -> jax.Array:
    """``b (J,)`` in N m: the margins times the magnitudes of the model's torques at
    ``(theta, omega, acc)`` (rad, rad/s, rad/s^2; module docstring)."""
    dtype = theta.dtype
    gravity = bias(rigid, theta, jnp.zeros_like(omega))
    # the velocity torques: Coriolis and centrifugal, viscous friction and the motors' back-EMF
    # damping r^2 kt ke / R (5 % on each motor constant moves it by up to 15 %)
    back_emf = voltage_gain(rigid, dtype) * jnp.asarray(rigid.back_emf, dtype) * jnp.asarray(rigid.gear, dtype)
    velocity = jnp.abs(bias(rigid, theta, omega) - gravity) + jnp.abs((jnp.asarray(rigid.viscous, dtype) + back_emf) * omega)
    inertial = jnp.sum(jnp.abs(mass_matrix(rigid, theta) * acc[None, :]), -1)  # element-wise: no tiny matrix product
    coulomb = jnp.asarray(rigid.coulomb, dtype) * jnp.abs(jnp.tanh(omega / jnp.asarray(rigid.coulomb_width, dtype)))
    return settings.acc_margin * inertial + settings.vel_margin * velocity + settings.gravity_margin * jnp.abs(gravity) + settings.coulomb_margin * coulomb
