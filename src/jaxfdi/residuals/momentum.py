"""Generalized momentum observer (De Luca et al.): a residual per joint that follows the external
(or fault) joint torque through first-order dynamics of time constant ``1 / K_O``.

Continuous time, coupled arm
----------------------------
With ``p = M(theta) omega`` and ``M' = C + C^T`` (the skew-symmetry of ``M' - 2 C``), the arm's
``M omega' + C omega + g + friction(omega) = tau + tau_ext`` gives
``p' = tau + C^T(theta, omega) omega - g(theta) - friction(omega) + tau_ext``: no acceleration
is needed. The observer

    r = K_O (p - p(0) - int_0^t (tau + C^T omega - g - friction + r) ds)

has ``r' = K_O (tau_ext - r)``, one decoupled first-order filter per joint. ``tau`` is the motor
torque reconstructed from the command voltage with the motor model of ``dynamics.motor_torque``
(``k_u u - k_omega omega``, back-EMF included). ``momentum_rate`` is the integrand
``tau + C^T omega - g - friction``; ``C^T omega = M' omega - C omega`` with ``M' omega`` one
forward-mode derivative of ``M(theta)`` along ``omega`` and ``C omega = bias - g``.

Measurements: the observer takes the joint angles and velocities as given. On the arm the
velocity would be the encoder difference ``(theta_n - theta_{n-1}) / dt`` (filtered); here the
simulator's state is passed in.

Discrete time: the integral over one sample, exactly as the model integrates it
-----------------------------------------------------------------------------------
The simulator holds the voltage ``u_n`` over the sample ``[t_n, t_n + dt]`` and integrates the
arm by RK4 sub-steps (``dynamics.rigid_step``). The integral over a sample is taken as the
momentum change of the model's own one-sample prediction from the measured state
``x_n = (theta_n, omega_n)``, driven by ``u_n`` and by the current residual ``r_n`` held over the
sample as an external torque:

    int_{t_n}^{t_n + dt} (tau + C^T omega - g - friction + r) ds  :=  p(Phi(x_n, u_n, r_n)) - p(x_n)

where ``Phi`` is ``rigid_step`` with the torque ``r_n`` added to the drive (as the extra voltage
``r_n / k_u``, which the motor model turns into exactly that torque). Along the model's
continuous solution the integrand *is* ``p'``, so the right side is the integral, evaluated
with the same RK4 sub-steps and stages as the plant (to the plant's own O(h^4) accuracy:
``tests/test_momentum.py`` checks it against a quadrature of ``momentum_rate``). The residual
then telescopes to

    r_n = K_O sum_{k < n} (p(x_{k+1}) - p(Phi(x_k, u_k, r_k))),

the accumulated one-sample momentum prediction errors. Why this discretisation:

- a rectangle rule (or any quadrature of ``momentum_rate`` along a path other than the one the
  plant integrated) leaves a momentum error per sample that ``K_O`` turns into a residual far
  above the 1e-9 a fault-free run with an exact model should show; even RK4 stages of a
  different path leave the plant's own per-sample error (docs/performance.md has the figures
  of a past measurement on the default arm). Here a model equal to the plant (``rigid_step``
  itself) gives ``r = 0`` up to rounding (below 1e-9 over 2 s of voltage sines,
  ``tests/test_momentum.py::test_plant_is_rigid_step_too``);
- holding ``r_n`` inside the prediction (rather than adding ``dt r_n`` to a prediction without
  it) makes a constant external torque an exact fixed point: at ``r = tau_ext`` the prediction
  is the plant, the error 0. Without it the fixed point is biased by the change of the other
  forces (back-EMF, friction, coupling) along the deviated path: several per cent low on the
  default arm (its joint time constants are 30-50 ms against the 1 ms sample;
  docs/performance.md);
- the discrete residual dynamics are ``r_{n+1} = r_n + K_O (dp_{ext} - dp(r_n))`` with the
  momentum increment of a held torque ``dp ~ dt tau (1 - O(dt / tau_joint))``: a first-order
  filter of pole ``1 - g`` with ``g ~ K_O dt``. It is stable for ``0 < K_O dt < 2``
  (``check_momentum``), monotone for ``K_O dt <= 1``; ``K_O dt`` well below 1 (e.g. 50 /s at
  1 ms) makes it the continuous ``exp(-K_O t)`` to ``O(K_O dt)``.

The cost is one extra plant step per sample (the model's), no ``C^T`` and no mass-matrix
derivative, and a blocked joint is no special case: the plant holds it, the model does not
know, and the residual becomes the brake's holding torque (after the momentum jump of the
braking itself) through the first-order lag. The lag leaks into the other joints at ``O(dt)``:
the prediction under the lagging residual moves the braked joint, and the back-EMF and friction
of that motion, coupled through ``M^-1``, reach the others (measured: about 1 % of a +-50 N m
brake torque, ``tests/test_momentum.py``).

Decoupled servos
----------------
For the servo ``tau omega' + omega = K u`` of ``core/plant.py`` the momentum is
``p = tau omega / K`` (V s) with ``p' = u - omega / K``; an input offset ``u + delta`` (an
actuator fault in volts) gives ``r' = K_O (delta - r)``. The sample's integral is again the
exact (ZOH) model prediction with ``u_n + r_n`` held: ``omega_hat = e^{-dt/tau} omega_n +
K (1 - e^{-dt/tau}) (u_n + r_n)``, so ``r_{n+1} = r_n + K_O tau (1 - e^{-dt/tau}) (delta - r_n)``
exactly (``servo_momentum_update``).

Functions are pure and unbatched (``(J,)`` arrays; ``jax.vmap`` over scenarios) and
differentiable in every argument, ``K_O`` included.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
from numpy.typing import ArrayLike, DTypeLike

from jaxfdi._validation import as_float_array, check_positive, check_range, is_concrete
from jaxfdi.core.observer import ObserverGains
from jaxfdi.dynamics import RigidArm, bias, friction, mass_matrix, motor_torque, rigid_step
from jaxfdi.fusion import DIRECT, Layout
from jaxfdi.plants import PlantModel, is_servo, plant_kind
from jaxfdi.residuals.base import ResidualGenerator


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class MomentumSettings(ResidualGenerator):
    """Gains of the momentum observer.

    As a residual generator it has no velocity sensor: it takes the encoder difference
    ``(y_n - y_{n-1}) / dt``. With the servo model it is the per-joint analogue
    (``servo_momentum_update``); with the rigid model the generalized momentum observer on the
    coupled arm, its torque divided by each joint's ``k_u = r kt / R`` (N m per V) so that it
    reads in volts like ``x_c1``. State: the observer's ``MomentumState`` and the last reading.

    Attributes:
      k_o: (J,) observer gains ``K_O`` in 1/s, > 0, with ``k_o * dt < 2`` (``check_momentum``);
        the residual's time constant is ``1 / k_o``.
    """

    k_o: jax.Array

    name: ClassVar[str] = "momentum"
    description: ClassVar[str] = "the generalized momentum observer (De Luca): an input-offset estimate (V)"
    offset_estimate: ClassVar[bool] = True
    threshold: ClassVar[tuple] = (0.7499, 0.5067, 0.2978)
    effort_gain: ClassVar[tuple] = (0.15, 0.15, 0.15)
    trainable: ClassVar[dict] = dict(k_o="logit_dt", effort_gain="logit")

    @classmethod
    def default(cls, n_joints: int, encoder_noise: float = 2e-4) -> MomentumSettings:
        """``K_O = 20 /s``: a 50 ms lag against the noise of the encoder difference."""
        return cls(k_o=np.full(n_joints, 20.0, np.float64))

    def check(self, model: PlantModel, n_joints: int, dt: ArrayLike, all_encoders: bool) -> None:
        """Shape, a stable residual (``0 < k_o dt < 2``), the order-2 servo or the rigid model, every encoder."""
        super().check(model, n_joints, dt, all_encoders)
        check_momentum(self, float(as_float_array("params.dt", dt, ())))
        if not (is_servo(model, 2) or plant_kind(model) == "rigid"):
            raise ValueError(f"generator {self.name!r} needs the nominal servo model of order 2 or the rigid model")
        self.needs_every_encoder(all_encoders)

    def consts(self, model: PlantModel, model_consts: tuple | RigidArm, dt: ArrayLike) -> tuple[jax.Array, jax.Array] | RigidArm:
        """The servos' ``(tau, gain)`` (from ``a11 = exp(-dt / tau)``, ``b1 = K (1 - a11)``) or the ``RigidArm``."""
        if is_servo(model):
            a11, b1 = model_consts[0][1][1], model_consts[1][1]
            return -dt / jnp.log(a11), b1 / (1 - a11)
        return model_consts

    def init(self, model: PlantModel, consts: tuple[jax.Array, jax.Array] | RigidArm, theta0: jax.Array) -> tuple[MomentumState, jax.Array]:
        """At rest: the observer's state and the first reading ``theta0``."""
        zeros = jnp.zeros_like(theta0)
        if is_servo(model):
            return servo_momentum_init(consts[0], consts[1], self, zeros), theta0
        return momentum_init(consts, self, theta0, zeros), theta0

    def update(
        self,
        fdi: ObserverGains,
        consts: tuple[jax.Array, jax.Array] | RigidArm,
        state: tuple[MomentumState, jax.Array],
        y: jax.Array,
        u: jax.Array,
        dt: ArrayLike,
        layout: Layout = DIRECT,
    ) -> tuple[tuple[MomentumState, jax.Array], jax.Array]:
        """The residual from the encoder difference (the coupled arm's in V: divided by ``k_u``)."""
        omega = (y - state[1]) / dt  # the encoder difference: no velocity sensor
        if is_servo(fdi.model):
            inner, r = servo_momentum_update(consts[0], consts[1], self, state[0], omega, u, dt)
            return (inner, y), r
        inner, r = momentum_update(consts, self, state[0], y, omega, u, dt, layout)
        return (inner, y), r / voltage_gain(consts, r.dtype)

    def angle(self, state: tuple[MomentumState, jax.Array]) -> jax.Array:
        """The last reading."""
        return state[1]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class MomentumState:
    """State of the momentum observer at sample ``n``.

    Attributes:
      integral: (J,) ``int_0^{t_n} (tau + C^T omega - g - friction + r) ds`` (N m s on the arm,
        V s on the servos), advanced through sample ``n - 1``.
      p0: (J,) the momentum at the first sample (N m s, or V s).
      r: (J,) the residual of the last update (N m, or V).
    """

    integral: jax.Array
    p0: jax.Array
    r: jax.Array


def check_momentum(settings: MomentumSettings, dt: ArrayLike) -> MomentumSettings:
    """Checks ``k_o`` (concrete values only; traced ones pass through).

    Raises:
      ValueError: naming ``k_o``, the first bad value and the allowed range: ``k_o`` must be
        finite, > 0 (1/s) and ``k_o * dt`` in ``(0, 2)`` (the discrete residual ``r_{n+1} =
        (1 - k_o dt) r_n + ...`` is unstable beyond), or ``dt`` is not > 0.
    """
    if is_concrete(settings.k_o):
        k_o = as_float_array("momentum k_o", settings.k_o)
        check_range("momentum k_o", k_o, 0.0, None, lo_open=True, unit="1/s")
        if is_concrete(dt):
            dt = check_positive("dt (sample time)", dt)
            check_range("momentum k_o * dt", k_o * dt, 0.0, 2.0, lo_open=True, hi_open=True, unit=f"(k_o < {2.0 / dt:g} 1/s at dt = {dt:g} s)")
    elif is_concrete(dt):
        check_positive("dt (sample time)", dt)
    return settings


def momentum_settings(k_o: ArrayLike, dt: ArrayLike) -> MomentumSettings:
    """Checked ``MomentumSettings``: ``k_o (J,)`` in 1/s for sample time ``dt`` in s."""
    k_o = as_float_array("momentum k_o", k_o)
    if k_o.ndim != 1:
        raise ValueError(f"momentum k_o must have shape (J,) (one gain per joint), got {k_o.shape}")
    return check_momentum(MomentumSettings(k_o), dt)


def momentum(rigid: RigidArm, theta: ArrayLike, omega: ArrayLike) -> jax.Array:
    """Generalized momentum ``p = M(theta) omega`` (N m s), (J,) from (J,) rad and rad/s."""
    return jnp.einsum("...jk,...k->...j", mass_matrix(rigid, theta), omega)


def momentum_rate(rigid: RigidArm, theta: ArrayLike, omega: ArrayLike, u: ArrayLike) -> jax.Array:
    """The observer's integrand ``tau + C^T(theta, omega) omega - g(theta) - friction(omega)``.

    ``tau = motor_torque(omega, u)``; ``C^T omega = M' omega - C omega`` with ``M' omega`` the
    derivative of ``M(theta)`` along ``omega`` times ``omega`` (one ``jvp``) and
    ``C omega = bias(theta, omega) - bias(theta, 0)``. Along the fault-free arm it equals
    ``d/dt (M omega)``. The sample update does not need it (module docstring); it is the
    continuous-time reference the tests check the update against.

    Args:
      theta: (J,) rad; omega: (J,) rad/s; u: (J,) V.
    Returns:
      (J,) in N m.
    """
    theta, omega, u = jnp.asarray(theta), jnp.asarray(omega), jnp.asarray(u)
    mdot = jax.jvp(lambda th: mass_matrix(rigid, th), (theta,), (omega,))[1]
    gravity = bias(rigid, theta, jnp.zeros_like(omega))
    c_omega = bias(rigid, theta, omega) - gravity
    return motor_torque(rigid, omega, u) + mdot @ omega - c_omega - gravity - friction(rigid, omega)


def voltage_gain(rigid: RigidArm, dtype: DTypeLike) -> jax.Array:
    """``k_u = r kt / R`` (N m/V) per joint: the joint torque of one volt at rest."""
    return jnp.asarray(rigid.gear, dtype) * jnp.asarray(rigid.torque_constant, dtype) / jnp.asarray(rigid.resistance, dtype)


def momentum_init(rigid: RigidArm, settings: MomentumSettings, theta0: ArrayLike, omega0: ArrayLike) -> MomentumState:
    """Observer state at the first sample: ``p0 = M(theta0) omega0``, integral and residual 0.

    Args:
      theta0: (J,) rad; omega0: (J,) rad/s (measured).
    """
    p0 = momentum(rigid, jnp.asarray(theta0), jnp.asarray(omega0))
    zero = jnp.zeros_like(p0)
    return MomentumState(zero, p0, zero)


def momentum_update(
    rigid: RigidArm, settings: MomentumSettings, state: MomentumState, theta: ArrayLike, omega: ArrayLike, u: ArrayLike, dt: ArrayLike, layout: Layout = DIRECT
) -> tuple[MomentumState, jax.Array]:
    """One sample of the momentum observer on the coupled arm.

    ``r_n = K_O (p(x_n) - p0 - integral_n)`` from the measurement ``x_n = (theta_n, omega_n)``,
    then the integral is advanced over the sample by the model's prediction driven by ``u_n``
    and ``r_n`` (module docstring). ``rigid`` is the observer's model of the arm (its
    ``substeps`` are the prediction's RK4 sub-steps); it knows no brakes.

    Args:
      rigid: the model arm; settings: ``MomentumSettings``; state: from ``momentum_init`` or
        the previous update.
      theta: (J,) measured joint angles in rad at ``t_n``; omega: (J,) measured joint velocities
        in rad/s at ``t_n`` (the encoder difference on a real arm).
      u: (J,) the voltage commanded over ``[t_n, t_n + dt]``, V.
      dt: sample time in s; layout: the static ``jaxfdi.fusion.Layout`` of the prediction.
    Returns:
      ``(state_next, r_n)``, ``r_n (J,)`` in N m: the external joint torque estimate.
    """
    check_momentum(settings, dt)
    theta, omega, u = jnp.asarray(theta), jnp.asarray(omega), jnp.asarray(u)
    p = momentum(rigid, theta, omega)
    r = settings.k_o * (p - state.p0 - state.integral)
    # the model's sample with r held as an external torque: the motor turns r / k_u volts into r
    theta_hat, omega_hat = rigid_step(rigid, theta, omega, u + r / voltage_gain(rigid, r.dtype), dt, layout=layout)
    integral = state.integral + (momentum(rigid, theta_hat, omega_hat) - p)
    return MomentumState(integral, state.p0, r), r


def servo_momentum_init(tau: ArrayLike, gain: ArrayLike, settings: MomentumSettings, omega0: ArrayLike) -> MomentumState:
    """Servo observer state at the first sample: ``p0 = tau omega0 / gain`` (V s).

    Args:
      tau: (J,) servo time constants in s; gain: (J,) velocity gains in rad/s/V;
      omega0: (J,) measured joint velocities in rad/s.
    """
    p0 = jnp.asarray(tau) * jnp.asarray(omega0) / jnp.asarray(gain)
    zero = jnp.zeros_like(p0)
    return MomentumState(zero, p0, zero)


def servo_momentum_update(
    tau: ArrayLike, gain: ArrayLike, settings: MomentumSettings, state: MomentumState, omega: ArrayLike, u: ArrayLike, dt: ArrayLike
) -> tuple[MomentumState, jax.Array]:
    """One sample of the momentum observer on the decoupled servos ``tau omega' + omega = K u``.

    ``p = tau omega / K``, ``p' = u - omega / K``; ``r_n = K_O (p_n - p0 - integral_n)``, then the
    integral advances by the exact ZOH prediction with ``u_n + r_n`` held (module docstring):
    ``r_{n+1} = r_n + K_O tau (1 - e^{-dt/tau}) (delta - r_n)`` for an input offset ``delta``.

    Args:
      tau: (J,) s; gain: (J,) rad/s/V (the observer's nominal servo); settings: ``k_o (J,)``.
      state: from ``servo_momentum_init`` or the previous update.
      omega: (J,) measured joint velocities at ``t_n`` in rad/s; u: (J,) V held over the sample.
      dt: sample time in s.
    Returns:
      ``(state_next, r_n)``, ``r_n (J,)`` in V: the input offset estimate.
    """
    check_momentum(settings, dt)
    tau, gain, omega, u = (jnp.asarray(x) for x in (tau, gain, omega, u))
    scale = tau / gain
    p = scale * omega
    r = settings.k_o * (p - state.p0 - state.integral)
    one_minus = -jnp.expm1(-dt / tau)
    omega_hat = (1 - one_minus) * omega + gain * one_minus * (u + r)
    integral = state.integral + scale * (omega_hat - omega)
    return MomentumState(integral, state.p0, r), r
