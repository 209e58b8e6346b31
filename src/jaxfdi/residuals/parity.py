"""Model parity relation (Chow-Willsky) of the nominal joint servos, per joint, with an
exponential window: the input-offset estimate it gives.

For a second-order discrete joint ``x_{n+1} = a x_n + b u_n``, ``y_n = x_n[0]``, the
Cayley-Hamilton theorem (``a^2 - tr(a) a + det(a) I = 0``) eliminates the unmeasured state
from three consecutive samples: the parity relation of the smallest window

    r_n = y_n - tr(a) y_{n-1} + det(a) y_{n-2} - h1 u_{n-1} - h2 u_{n-2} = 0,

with the Markov parameters ``h1 = c b = b0`` and ``h2 = c a b - tr(a) c b = a01 b1 - a11 b0``
(``c = (1, 0)``). It holds exactly on the healthy nominal model, whatever the initial state
(the left null space of the window's observability matrix). An input offset ``delta`` (V)
over the window moves it by ``g delta`` with ``g = h1 + h2``, so ``r_n / g`` is a one-window
estimate of the offset in volts, like the corrective control ``x_c1``: a blocked servo joint
(its angle held, ``1 - tr(a) + det(a) = 0`` for the servo's integrator) gives
``r_n = -(h1 u_{n-1} + h2 u_{n-2})``, about ``-g u``: ``delta = -u``. That estimate is dominated by the encoder noise (``g`` is of
order ``K dt^2 / tau``: about 2e-5 rad/V at the defaults), so it is averaged over an
exponential window,

    e_n = forget e_{n-1} + (1 - forget) r_n / g,

whose noise mostly telescopes (the ``y`` part of ``r`` is a second difference). ``e`` (V) is
the residual; its lag is about ``1 / (1 - forget)`` samples.

Functions are pure and unbatched (``(J,)`` arrays per joint, ``vmap`` over scenarios),
element-wise and differentiable.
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


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ParitySettings(ResidualGenerator):
    """Window of the parity estimate.

    Attributes:
      forget: () forgetting factor of the exponential window, in (0, 1) (per sample).
    """

    forget: jax.Array

    name: ClassVar[str] = "parity"
    description: ClassVar[str] = "the servos' model parity relation (Chow-Willsky): a windowed input-offset estimate (V)"
    offset_estimate: ClassVar[bool] = True
    threshold: ClassVar[tuple] = (0.3762, 0.2556, 0.149)
    effort_gain: ClassVar[tuple] = (0.15, 0.15, 0.15)
    trainable: ClassVar[dict] = dict(forget="logit", effort_gain="logit")
    scalars: ClassVar[tuple] = ("forget",)

    @classmethod
    def default(cls, n_joints: int, encoder_noise: float = 2e-4) -> ParitySettings:
        """A window of about 100 samples (``forget = 0.99``)."""
        return cls(forget=np.float64(0.99))

    def check(self, model: PlantModel, n_joints: int, dt: ArrayLike, all_encoders: bool) -> None:
        """``forget`` in (0, 1), the order-2 servo model, every encoder."""
        super().check(model, n_joints, dt, all_encoders)
        check_parity(self)
        self.needs_servo2(model)
        self.needs_every_encoder(all_encoders)

    def consts(self, model: PlantModel, model_consts: tuple, dt: ArrayLike) -> tuple:
        """``parity_coefficients`` of the nominal servos."""
        return parity_coefficients(model_consts)

    def init(self, model: PlantModel, consts: tuple, theta0: jax.Array) -> ParityState:
        """At rest at ``theta0``."""
        return parity_init(theta0)

    def update(
        self, fdi: ObserverGains, consts: tuple, state: ParityState, y: jax.Array, u: jax.Array, dt: ArrayLike, layout: Layout | None = None
    ) -> tuple[ParityState, jax.Array]:
        """``parity_update``: the windowed estimate ``e_n``."""
        return parity_update(self, consts, state, y, u)

    def angle(self, state: ParityState) -> jax.Array:
        """The last reading."""
        return state.y1


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ParityState:
    """The last two samples and the windowed estimate (all (J,)).

    Attributes:
      y1, y2: ``y_{n-1}``, ``y_{n-2}`` in rad.
      u1, u2: ``u_{n-1}``, ``u_{n-2}`` in V.
      estimate: ``e_{n-1}``, the windowed input-offset estimate in V.
    """

    y1: jax.Array
    y2: jax.Array
    u1: jax.Array
    u2: jax.Array
    estimate: jax.Array


def check_parity(settings: ParitySettings) -> None:
    """Checks a concrete ``forget`` in (0, 1) (``ValueError`` naming it); traced ones pass."""
    if is_concrete(settings.forget):
        forget = as_float_array("ParitySettings.forget", settings.forget)
        check_range("ParitySettings.forget", forget, 0.0, 1.0, lo_open=True, hi_open=True, unit="per sample")


def parity_coefficients(coeffs: tuple) -> tuple:
    """``(tr, det, h1, h2, g)`` (each (J,)) of ``jaxfdi.core.plant.split(model)`` of an order-2 model."""
    (a00, a01), (a10, a11) = coeffs[0]
    b0, b1 = coeffs[1]
    h2 = a01 * b1 - a11 * b0  # c a b - tr(a) c b
    return a00 + a11, a00 * a11 - a01 * a10, b0, h2, b0 + h2


def parity_init(theta0: ArrayLike) -> ParityState:
    """At rest at ``theta0 (J,)`` rad: the past samples at ``theta0`` and zero commands."""
    theta0 = jnp.asarray(theta0)
    zero = jnp.zeros_like(theta0)
    return ParityState(theta0, theta0, zero, zero, zero)


def parity_residual(pc: tuple, state: ParityState, y: jax.Array) -> jax.Array:
    """The parity relation ``r_n (J,)`` in rad from ``y_n (J,)`` and the last two samples
    (``pc = parity_coefficients(coeffs)``)."""
    tr, det, h1, h2, _ = pc
    return y - tr * state.y1 + det * state.y2 - h1 * state.u1 - h2 * state.u2


def parity_update(settings: ParitySettings, pc: tuple, state: ParityState, y: jax.Array, u: jax.Array) -> tuple[ParityState, jax.Array]:
    """One sample: ``(state_next, e_n)``.

    Args:
      settings: ``ParitySettings``.
      pc: ``parity_coefficients(split(model))`` of the nominal order-2 joint model, computed
        once outside the scan.
      state: from ``parity_init`` or the previous update.
      y: (J,) measured angles ``y_n`` in rad.
      u: (J,) the command ``u_n`` in V (it enters the relation of the next two samples).
    Returns:
      ``e_n (J,)`` in V: the windowed input-offset estimate (``-u`` on a blocked joint).
    """
    r = parity_residual(pc, state, y)
    estimate = settings.forget * state.estimate + (1 - settings.forget) * (r / pc[4])
    return ParityState(y, state.y1, u, state.u1, estimate), estimate
