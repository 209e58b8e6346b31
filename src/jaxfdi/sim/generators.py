"""The residual generator inside the scan: one interface, five implementations.

``SimParams.generator`` picks it by its type (a pytree's type is part of its structure, so
each generator compiles its own program and its numbers never recompile):

| ``generator`` | name | residual fed to the detector, per joint |
| --- | --- | --- |
| ``None`` | ``observer`` | the paper's corrective control ``x_c1`` (V) of ``SimParams.observer`` |
| ``MomentumSettings`` | ``momentum`` | the momentum observer's input-offset estimate (V) |
| ``KalmanSettings`` | ``kalman`` | the windowed normalised innovation (dimensionless, 1 when healthy) |
| ``ImmSettings`` | ``imm`` | ``-log P(healthy)`` of the healthy/blocked bank (the softplus of the blocked mode's log-odds) |
| ``ParitySettings`` | ``parity`` | the windowed parity input-offset estimate (V) |

Per sample ``n`` of one scenario, ``generator_update`` takes the FDI structure's angles ``y_n``
and the command ``u_n`` and returns the residual of sample ``n``; the detector, the diagnosis
and the supervisor act on it alike. The kinematic parity between the gripper and the encoders,
``r_g = X_g - T(y)`` (section 5), comes on top of any generator when the gripper is among the
outputs.

The momentum observer has no velocity sensor: it takes the encoder difference
``(y_n - y_{n-1}) / dt``. With the servo model it is the per-joint analogue
(``servo_momentum_update``); with the rigid model (``default_params(model="rigid")``) the
generalized momentum observer on the coupled arm, its torque divided by each joint's
``k_u = r kt / R`` (N m per V) so that it reads in volts like ``x_c1``. The filters and the
parity relation use the nominal servo model (order 2), on either plant.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi._validation import as_float_array
from jaxfdi.core.observer import observer_output, observer_update
from jaxfdi.core.plant import JointModel
from jaxfdi.dynamics import RigidArm
from jaxfdi.residuals.kalman import ImmSettings, KalmanSettings, check_imm, check_kalman, imm_estimate, imm_init, imm_update, kalman_init, kalman_update
from jaxfdi.residuals.momentum import (
    MomentumSettings,
    check_momentum,
    momentum_init,
    momentum_update,
    servo_momentum_init,
    servo_momentum_update,
    voltage_gain,
)
from jaxfdi.residuals.parity import ParitySettings, check_parity, parity_coefficients, parity_init, parity_update
from jaxfdi.sim.plants import advance_model, initial_state

GENERATORS = ("observer", "momentum", "kalman", "imm", "parity")
SETTINGS = {"momentum": MomentumSettings, "kalman": KalmanSettings, "imm": ImmSettings, "parity": ParitySettings}

# generators whose residual estimates an input offset in V (``x_c1`` and its peers): a blocked
# joint reads ``-u``, so ``k_hat = -r u / u^2`` (eq. 9) applies and the adaptive threshold
# ``a |u|`` keeps its meaning
OFFSET_ESTIMATES = ("observer", "momentum", "parity")

# the detector's defaults per generator for 3 joints: alarm levels h (the residual's unit) and
# the adaptive-threshold gain a (V per V of command; 0 where the residual is not in volts). The
# thresholds are calibrated like the observer's: the 1 - alpha_j quantile of 65536 noisy
# fault-free runs (``tuning.calibrate_thresholds``, 2.5e-4 false alarms per run, seed 0;
# ``experiments/residual_comparison.py`` reproduces them)
GENERATOR_DETECTORS = dict(
    observer=dict(threshold=(0.1299, 0.1065, 0.0863), effort_gain=(0.15, 0.15, 0.15)),
    momentum=dict(threshold=(0.7499, 0.5067, 0.2978), effort_gain=(0.15, 0.15, 0.15)),
    kalman=dict(threshold=(6.457, 7.9345, 9.9535), effort_gain=(0.0, 0.0, 0.0)),
    imm=dict(threshold=(6.0933, 6.0541, 5.9879), effort_gain=(0.0, 0.0, 0.0)),
    parity=dict(threshold=(0.3762, 0.2556, 0.149), effort_gain=(0.15, 0.15, 0.15)),
)


def generator_name(settings) -> str:
    """The name of a ``SimParams.generator`` value (``None``: the paper's observer)."""
    if settings is None:
        return "observer"
    for name, cls in SETTINGS.items():
        if isinstance(settings, cls):
            return name
    raise ValueError(
        f"params.generator must be None (the paper's observer) or one of {', '.join(c.__name__ for c in SETTINGS.values())}, got {type(settings).__name__}"
    )


def check_generator_name(name) -> str:
    """A generator name among ``GENERATORS`` (``ValueError`` listing them otherwise)."""
    if not isinstance(name, str) or name not in GENERATORS:
        raise ValueError(f"generator: unknown residual generator {name!r}; known: {', '.join(GENERATORS)}")
    return name


def default_generator(name: str, n_joints: int, encoder_noise: float = 2e-4):
    """The default settings of generator ``name`` for ``n_joints`` joints (None for the
    observer, whose gains are ``SimParams.observer``).

    The filters' measurement variance is the default encoder noise squared; their process
    noise on the velocity covers the 5 % plant mismatch (an input error of about 0.05 |u| moves
    the velocity by ``b1 * 0.05 |u|``, a few mrad/s per sample); the momentum gain and the
    windows trade lag (``1 / k_o``, ``1 / (1 - forget)`` samples) against the noise.
    """
    check_generator_name(name)
    full = lambda v: np.full(n_joints, v, np.float64)  # noqa: E731
    r = full(encoder_noise**2)
    if name == "momentum":
        return MomentumSettings(k_o=full(20.0))
    if name == "kalman":
        return KalmanSettings(q_theta=full(1e-10), q_omega=full(1e-5), r=r, forget=np.float64(0.98))
    if name == "imm":
        # the blocked mode as diffuse as the healthy one: at rest (u = 0) the two predict the
        # same and neither may gain; a rare switch keeps the prior healthy over a run
        return ImmSettings(q_theta=full(1e-10), q_omega=full(1e-5), r=r, p_switch=np.float64(1e-4), q_theta_blocked=full(1e-10), q_omega_blocked=full(1e-5))
    if name == "parity":
        return ParitySettings(forget=np.float64(0.99))
    return None


def check_generator(settings, model, n_joints: int, dt, all_encoders: bool) -> None:
    """Checks a concrete generator against the FDI model and outputs (``ValueError`` naming
    the field): its own ranges (positive definite covariances, a stable momentum residual,
    forgetting factors in (0, 1)), per-joint fields of shape (J,), a model it can use (the
    filters and the parity relation need the order-2 servo model) and, for any generator but
    the observer, every encoder among the outputs (only the observer has a model angle to put
    in place of a missing one)."""
    name = generator_name(settings)
    if name == "observer":
        return
    for field in ("q_theta", "q_omega", "r", "q_theta_blocked", "q_omega_blocked", "k_o"):
        if hasattr(settings, field) and np.shape(getattr(settings, field)) != (n_joints,):
            raise ValueError(f"params.generator.{field} must have shape ({n_joints},) (one per joint), got {np.shape(getattr(settings, field))}")
    for field in ("forget", "p_switch"):
        if hasattr(settings, field) and np.shape(getattr(settings, field)) != ():
            raise ValueError(f"params.generator.{field} must be a scalar, got shape {np.shape(getattr(settings, field))}")
    if name == "kalman":
        check_kalman(settings)
    elif name == "imm":
        check_imm(settings)
    elif name == "parity":
        check_parity(settings)
    else:
        check_momentum(settings, float(as_float_array("params.dt", dt, ())))
    servo2 = isinstance(model, JointModel) and model.order == 2
    if not servo2 and not (name == "momentum" and isinstance(model, RigidArm)):
        raise ValueError(
            f"generator {name!r} needs the nominal servo model of order 2 (default_params(model='servo')); the momentum observer also takes the rigid model"
        )
    if not all_encoders:
        raise ValueError(
            f"generator {name!r} needs every encoder among the outputs (only the paper's observer has a model angle for a joint it does not measure)"
        )


def generator_consts(settings, model, model_consts, dt):
    """What ``generator_update`` needs of the FDI model, computed once per rollout outside the
    scan: the split servo coefficients (observer, filters), the parity relation's
    coefficients, the servo ``(tau, gain)`` or the ``RigidArm`` (momentum)."""
    name = generator_name(settings)
    if name == "parity":
        return parity_coefficients(model_consts)
    if name == "momentum" and isinstance(model, JointModel):
        a11, b1 = model_consts[0][1][1], model_consts[1][1]
        return -dt / jnp.log(a11), b1 / (1 - a11)  # tau and the gain: a11 = exp(-dt / tau), b1 = K (1 - a11)
    return model_consts


def generator_init(settings, model, consts, theta0):
    """The generator at rest at ``theta0 (J,)`` rad (unbatched)."""
    zeros = jnp.zeros_like(theta0)
    name = generator_name(settings)
    if name == "observer":
        return initial_state(model, theta0), zeros  # model state, residual integral q
    if name == "kalman":
        return kalman_init(settings, theta0), zeros  # posterior, the last command
    if name == "imm":
        return imm_init(settings, theta0), zeros
    if name == "parity":
        return parity_init(theta0)
    if isinstance(model, RigidArm):
        return momentum_init(consts, settings, theta0, zeros), theta0  # and the last reading
    return servo_momentum_init(consts[0], consts[1], settings, zeros), theta0


def generator_angle(settings, state):
    """The generator's joint angles ``(J,)`` rad before the sample's update: the model's (the
    observer), the filters' estimates, the last reading (parity, momentum)."""
    name = generator_name(settings)
    if name == "observer":
        return state[0][0]
    if name == "kalman":
        return state[0].theta
    if name == "imm":
        return imm_estimate(state[0]).theta
    if name == "parity":
        return state.y1
    return state[1]


def generator_update(params, model, consts, state, y, u):
    """One sample ``n`` of the generator of ``params``: ``(state_next, residual_n (J,))``.

    Args:
      params: the ``SimParams`` (its ``generator``, ``observer`` and ``dt``).
      model: ``params.observer.model`` (its type picks the servo or rigid variant).
      consts: ``generator_consts``.
      y: (J,) the FDI structure's angles ``y_n`` in rad.
      u: (J,) the command ``u_n`` in V.
    """
    settings, dt = params.generator, params.dt
    name = generator_name(settings)
    if name == "observer":
        xm, q = state
        x_c1 = observer_output(params.observer, y, xm, q)
        return observer_update(consts, y, xm, q, u, x_c1, dt, lambda c, x, v: advance_model(model, c, x, v, dt=dt)), x_c1
    if name == "kalman":
        post, _, stat = kalman_update(settings, consts, state[0], y, state[1])
        return (post, u), stat
    if name == "imm":
        post, _, log_odds = imm_update(settings, consts, state[0], y, state[1])
        # -log P(healthy) = softplus(log-odds) >= 0: the evidence for the blocked mode, smooth
        # (a floor at even odds would make the fault-free peaks tie at 0, with no gradient)
        return (post, u), jax.nn.softplus(log_odds)
    if name == "parity":
        return parity_update(settings, consts, state, y, u)
    omega = (y - state[1]) / dt  # the encoder difference: no velocity sensor
    if isinstance(model, RigidArm):
        inner, r = momentum_update(consts, settings, state[0], y, omega, u, dt)
        return (inner, y), r / voltage_gain(consts, r.dtype)
    inner, r = servo_momentum_update(consts[0], consts[1], settings, state[0], omega, u, dt)
    return (inner, y), r
