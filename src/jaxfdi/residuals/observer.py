"""The paper's residual generator (fig. 2, eq. 3-5, 9): the nominal model made to follow the
measured joints by the corrective control ``x_c1``, as a ``ResidualGenerator``.

Its numbers are not its own fields: the gains ``K_R``, ``K_I`` and the nominal model are
``SimParams.observer`` (``jaxfdi.core.observer.ObserverGains``), which the other generators
read for the model too. The equations are in ``jaxfdi.core.observer``; this module puts them
behind the protocol, with the model stepped by ``jaxfdi.plants`` (the decoupled servos, option
(a), or the nominal coupled arm, option (b)).
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp

from jaxfdi.core.observer import ObserverGains, observer_output, residual_integral
from jaxfdi.fusion import DIRECT, Layout
from jaxfdi.plants import PlantModel, advance_model, initial_state, is_servo
from jaxfdi.residuals.base import ResidualGenerator


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ObserverSettings(ResidualGenerator):
    """The paper's observer (no numbers of its own: its gains are ``SimParams.observer``).

    State: ``(xm, q)``, the model state (a tuple of components (J,), ``xm[0]`` the model angle)
    and the residual integral ``q (J,)`` rad s. Residual: ``x_c1 (J,)`` in V.
    """

    name: ClassVar[str] = "observer"
    description: ClassVar[str] = "the paper's model-following observer: the corrective control x_c1 (V)"
    offset_estimate: ClassVar[bool] = True
    threshold: ClassVar[tuple] = (0.1299, 0.1065, 0.0863)
    effort_gain: ClassVar[tuple] = (0.15, 0.15, 0.15)
    trainable: ClassVar[dict] = dict(k_r="log", k_i="log", effort_gain="logit")
    observer_loop: ClassVar[bool] = True

    @classmethod
    def default(cls, n_joints: int, encoder_noise: float = 2e-4) -> ObserverSettings:
        """The paper's observer (its gains come with ``SimParams.observer``)."""
        return cls()

    def check(self, model: PlantModel, n_joints: int, dt, all_encoders: bool) -> None:
        """Any nominal model and any output set (a joint it does not measure gets the model's angle)."""

    def init(self, model: PlantModel, consts, theta0: jax.Array):
        """The model at rest at ``theta0 (J,)`` and ``q = 0``."""
        return initial_state(model, theta0), jnp.zeros_like(theta0)

    def update(self, fdi: ObserverGains, consts, state, y: jax.Array, u: jax.Array, dt, layout: Layout = DIRECT):
        """``x_c1,n`` from ``y_n`` (eq. 4), then the model driven by ``u_n + x_c1,n`` and ``q``
        advanced to ``n + 1`` (eq. 3, 5)."""
        xm, q = state
        x_c1 = observer_output(fdi, y, xm, q)
        return (advance_model(fdi.model, consts, xm, u + x_c1, dt=dt, layout=layout), residual_integral(q, y, xm, dt)), x_c1

    def angle(self, state) -> jax.Array:
        """The model angle ``y_m (J,)``."""
        return state[0][0]

    def elementwise(self, model: PlantModel) -> bool:
        """Element-wise on the decoupled servos (the coupled arm's model couples the joints)."""
        return is_servo(model)
