"""The FDI structure of fig. 2 (eq. 3-5, 9): a nominal plant model that is made to follow
the measured joints by a corrective PI control ``x_c1``.

The model ``x_m`` is driven by ``u + x_c1`` with ``x_c1 = K_R (y - y_m) + K_I q`` and
``q_{n+1} = q_n + Ts (y_n - y_m,n)``. In steady state ``x_c1`` carries the fault (eq. 9);
for a blocked joint the model must stand still, so ``x_c1 -> -u`` and
``k_hat = -x_c1 / u`` estimates ``k`` while the joint is driven.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi.core.plant import JointModel, model_step


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ObserverGains:
    """Gains of the corrective control and the nominal model it corrects.

    Attributes:
      k_r: (J,) proportional gain ``K_R`` in V/rad.
      k_i: (J,) integral gain ``K_I`` in V/(rad s).
      model: nominal discrete joint models, ``a (J, n, n)``, ``b (J, n)``.
    """

    k_r: jax.Array
    k_i: jax.Array
    model: JointModel


def observer_output(gains: ObserverGains, y: jax.Array, xm, q: jax.Array) -> jax.Array:
    """Corrective control ``x_c1 (J,)`` in V from measurement ``y (J,)``, model state ``xm``
    (tuple of n components (J,), ``xm[0]`` the model angle) and residual integral ``q (J,)``."""
    return gains.k_r * (y - xm[0]) + gains.k_i * q


def observer_update(model_coeffs, y, xm, q, u, x_c1, dt):
    """Advances the model (``split`` coefficients) and the residual integral: ``(xm_next, q_next)``."""
    return model_step(model_coeffs, xm, u + x_c1), q + dt * (y - xm[0])


def loop_matrix(gains: ObserverGains, dt) -> np.ndarray:
    """Closed-loop matrix of the discrete observer loop, per joint: (J, n + 1, n + 1).

    State ``(x_m, q)`` with the measurement held at zero:
    ``x_m+ = (a - b K_R c) x_m + b K_I q``, ``q+ = q - Ts c x_m``.
    Its spectral radius below 1 means the FDI structure is asymptotically stable.
    """
    a = jnp.asarray(gains.model.a)
    b = jnp.asarray(gains.model.b)
    k_r = jnp.asarray(gains.k_r)
    k_i = jnp.asarray(gains.k_i)
    n = a.shape[-1]
    c = jnp.zeros(n, a.dtype).at[0].set(1.0)
    top = jnp.concatenate([a - b[..., :, None] * k_r[..., None, None] * c, (b * k_i[..., None])[..., :, None]], -1)
    bottom = jnp.concatenate([jnp.broadcast_to(-dt * c, a.shape[:-2] + (1, n)), jnp.ones(a.shape[:-2] + (1, 1), a.dtype)], -1)
    return jnp.concatenate([top, bottom], -2)


def spectral_radius(gains: ObserverGains, dt) -> jax.Array:
    """Spectral radius of the observer loop per joint, (J,). Below 1: stable."""
    return jnp.max(jnp.abs(jnp.linalg.eigvals(loop_matrix(gains, dt))), axis=-1)
