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

from jaxfdi._validation import param
from jaxfdi.core.plant import JointModel


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ObserverGains:
    """Gains of the corrective control and the nominal model it corrects.

    Attributes:
      k_r: (J,) proportional gain ``K_R`` in V/rad.
      k_i: (J,) integral gain ``K_I`` in V/(rad s).
      model: nominal discrete joint models, ``a (J, n, n)``, ``b (J, n)``.
    """

    k_r: jax.Array = param(lo=0.0, lo_open=True, unit="V/rad", per_joint=True, doc="observer gain K_R")
    k_i: jax.Array = param(lo=0.0, unit="V/(rad s)", per_joint=True, doc="observer gain K_I")
    model: JointModel


def observer_output(gains: ObserverGains, y: jax.Array, xm, q: jax.Array) -> jax.Array:
    """Corrective control ``x_c1 (J,)`` in V from measurement ``y (J,)``, model state ``xm``
    (tuple of n components (J,), ``xm[0]`` the model angle) and residual integral ``q (J,)``."""
    return gains.k_r * (y - xm[0]) + gains.k_i * q


def residual_integral(q: jax.Array, y: jax.Array, xm, dt) -> jax.Array:
    """The residual integral of the next sample, ``q_{n+1} = q_n + Ts (y_n - y_m,n)`` (J,) rad s
    (the model itself is advanced, driven by ``u + x_c1``, by ``jaxfdi.plants.advance_model``)."""
    return q + dt * (y - xm[0])


def loop_matrix(gains: ObserverGains, dt, xp=jnp):
    """Closed-loop matrix of the discrete observer loop, per joint: (..., J, n + 1, n + 1).

    State ``(x_m, q)`` with the measurement held at zero:
    ``x_m+ = (a - b K_R c) x_m + b K_I q``, ``q+ = q - Ts c x_m``.
    Its spectral radius below 1 means the FDI structure is asymptotically stable. Gains may
    carry leading batch axes ``k_r, k_i (..., J)``; ``xp=numpy`` builds it on the host in
    float64 (for many candidate gains at once).
    """
    k_r, k_i = xp.asarray(gains.k_r), xp.asarray(gains.k_i)
    batch = xp.broadcast_shapes(k_r.shape, k_i.shape, np.shape(gains.model.b)[:-1])
    n = np.shape(gains.model.a)[-1]
    a = xp.broadcast_to(xp.asarray(gains.model.a), batch + (n, n))
    b = xp.broadcast_to(xp.asarray(gains.model.b), batch + (n,))
    k_r, k_i = xp.broadcast_to(k_r, batch), xp.broadcast_to(k_i, batch)
    c = xp.broadcast_to(xp.eye(1, n, dtype=a.dtype)[0], batch + (1, n))  # the angle is state 0
    top = xp.concatenate([a - b[..., :, None] * k_r[..., None, None] * c, (b * k_i[..., None])[..., :, None]], -1)
    bottom = xp.concatenate([-dt * c, xp.ones(batch + (1, 1), a.dtype)], -1)
    return xp.concatenate([top, bottom], -2)


def spectral_radius(gains: ObserverGains, dt) -> jax.Array:
    """Spectral radius of the observer loop per joint, (J,). Below 1: stable."""
    return jnp.max(jnp.abs(jnp.linalg.eigvals(loop_matrix(gains, dt))), axis=-1)
