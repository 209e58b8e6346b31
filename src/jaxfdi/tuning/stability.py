"""Bounds on the observer loop: characteristic polynomial, Schur-Cohn margins, the loop
radius bound (stable with margin and faster than the plant's PI loop).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi._validation import check_range
from jaxfdi.core.observer import ObserverGains, loop_matrix, spectral_radius
from jaxfdi.sim.params import SimParams
from jaxfdi.sim.run import cast_floats


def char_poly(m: jax.Array) -> jax.Array:
    """Characteristic polynomial ``det(z I - m)`` of ``m (..., d, d)`` by Faddeev-LeVerrier:
    (..., d + 1) coefficients, highest power first (leading 1). Differentiable, no eigvals."""
    d = m.shape[-1]
    eye = jnp.broadcast_to(jnp.eye(d, dtype=m.dtype), m.shape)
    coeffs = [jnp.ones(m.shape[:-2], m.dtype)]
    mk = jnp.zeros_like(m)
    for k in range(1, d + 1):
        mk = m @ (mk + coeffs[-1][..., None, None] * eye)
        coeffs.append(-jnp.trace(mk, axis1=-2, axis2=-1) / k)
    return jnp.stack(coeffs, -1)


def schur_cohn(coeffs: jax.Array) -> jax.Array:
    """Schur-Cohn (Jury) reflection coefficients of real polynomials ``(..., d + 1)`` (highest
    power first): ``(..., d)``. All roots lie strictly inside the unit circle iff every
    ``|k_i| < 1``. Step: ``k = a_0 / a_d``, ``p <- (p - k p*) / z`` with ``p*`` the reversed
    polynomial."""
    a = coeffs
    ks = []
    for _ in range(coeffs.shape[-1] - 1):
        k = a[..., -1] / a[..., 0]
        ks.append(k)
        a = (a - k[..., None] * a[..., ::-1])[..., :-1]
    return jnp.stack(ks, -1)


def stability_margins(gains: ObserverGains, dt, radius) -> jax.Array:
    """``1 - k_i^2`` of the observer loop's characteristic polynomial scaled by ``radius``
    (``p(r w) / r^d``): (J, d), all > 0 iff every pole has ``|z| < radius``.

    Args:
      gains: observer gains and nominal model; dt: sample time in s; radius: (J,) or ().
    """
    m = loop_matrix(gains, dt)
    c = char_poly(m)
    d = c.shape[-1] - 1
    r = jnp.broadcast_to(jnp.asarray(radius, c.dtype), c.shape[:-1])
    scaled = c / r[..., None] ** jnp.broadcast_to(jnp.arange(d + 1, dtype=c.dtype), c.shape)  # coefficient of z^(d-i) over r^i
    k = schur_cohn(scaled)
    return 1.0 - k * k


def controller_radius(params: SimParams) -> jax.Array:
    """Spectral radius of the real plant's PI loop with the nominal joints, (J,): the
    plant's own closed-loop response, which the FDI structure must beat."""
    gains = ObserverGains(k_r=params.controller.kp, k_i=params.controller.ki, model=params.observer.model)
    return spectral_radius(gains, params.dt)


def default_radius(params: SimParams, rho_max: float = 0.999, speed_ratio: float = 1.0) -> np.ndarray:
    """``r_j = min(rho_max, rho_ctrl_j ** speed_ratio)`` (J,): stable with margin, and the
    slowest observer mode at least ``speed_ratio`` times faster than the plant's PI loop."""
    check_range("rho_max", rho_max, 0.0, 1.0, lo_open=True, hi_open=True)
    check_range("speed_ratio", speed_ratio, 0.0, None)
    rho_c = np.asarray(controller_radius(cast_floats(params, jnp.float64) if jax.config.jax_enable_x64 else params), np.float64)
    return np.minimum(rho_max, rho_c**speed_ratio)


def loop_radii(base: SimParams, k_r, k_i) -> np.ndarray:
    """Spectral radii of the observer loop (``observer.loop_matrix``) for many gain sets at
    once, on the host in float64: ``k_r, k_i (..., J)`` -> (..., J)."""
    gains = dataclasses.replace(base.observer, k_r=np.asarray(k_r, np.float64), k_i=np.asarray(k_i, np.float64))
    model = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), gains.model)
    m = loop_matrix(dataclasses.replace(gains, model=model), float(base.dt), xp=np)
    return np.abs(np.linalg.eigvals(m)).max(-1)


def n_feasible(candidates, base: SimParams, radius=None) -> int:
    """How many of ``candidates`` satisfy the observer-loop bound of ``search``."""
    radius = default_radius(base) if radius is None else np.asarray(radius, np.float64)
    j = np.shape(base.observer.k_r)
    k_r = np.stack([np.broadcast_to(c[0], j) for c in candidates])
    k_i = np.stack([np.broadcast_to(c[1], j) for c in candidates])
    return int(np.all(loop_radii(base, k_r, k_i) < radius, -1).sum())
