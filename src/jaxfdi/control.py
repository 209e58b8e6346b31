"""The real controller (eq. 2): per-joint PI with saturation and clamping anti-windup,
and minimum-jerk set-point trajectories."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PIGains:
    """Per-joint PI position controller ``u = sat(kp e + ki z)``.

    Attributes:
      kp: (J,) proportional gain in V/rad.
      ki: (J,) integral gain in V/(rad s).
      u_max: (J,) command saturation in V.
    """

    kp: jax.Array
    ki: jax.Array
    u_max: jax.Array


def minimum_jerk(start: jax.Array, goal: jax.Array, t0, duration, t) -> jax.Array:
    """Quintic minimum-jerk set point, holding ``start`` before ``t0`` and ``goal`` after.

    ``v(t) = start + (goal - start) s^3 (10 - 15 s + 6 s^2)``, ``s = clip((t - t0)/duration, 0, 1)``.

    Args:
      start, goal: (..., J) joint angles in rad.
      t0, duration: (...) move start and duration in s (duration > 0).
      t: (...) time in s.
    Returns:
      (..., J) set points in rad.
    """
    s = jnp.clip((t - t0) / duration, 0.0, 1.0)[..., None]
    blend = s * s * s * (10.0 + s * (-15.0 + 6.0 * s))
    return start + (goal - start) * blend


def pi_control(gains: PIGains, error: jax.Array, integral: jax.Array, dt) -> tuple[jax.Array, jax.Array]:
    """One PI sample with clamping anti-windup.

    Args:
      gains: PI gains and saturation.
      error: (J,) ``e = v - y`` in rad.
      integral: (J,) integrator state ``z`` in rad s.
      dt: sample time in s.
    Returns:
      ``(u (J,) in V, z_next (J,))``. The integrator stops while the unsaturated command is
      beyond the limit and the error would push it further out.
    """
    unsat = gains.kp * error + gains.ki * integral
    u = jnp.clip(unsat, -gains.u_max, gains.u_max)
    winding = ((unsat > gains.u_max) & (error > 0)) | ((unsat < -gains.u_max) & (error < 0))
    z_next = integral + jnp.where(winding, 0.0, dt * error)
    return u, z_next
