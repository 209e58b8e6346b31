"""The real controller (eq. 2): per-joint PI with saturation and clamping anti-windup,
and minimum-jerk (quintic) set-point trajectories.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxfdi._validation import param


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PIGains:
    """Per-joint PI position controller ``u = sat(kp e + ki z)``.

    Attributes:
      kp: (J,) proportional gain in V/rad.
      ki: (J,) integral gain in V/(rad s).
      u_max: (J,) command saturation in V.
    """

    kp: jax.Array = param(lo=0.0, lo_open=True, unit="V/rad", per_joint=True, doc="PI proportional gain")
    ki: jax.Array = param(lo=0.0, unit="V/(rad s)", per_joint=True, doc="PI integral gain")
    u_max: jax.Array = param(lo=0.0, lo_open=True, unit="V", per_joint=True, doc="command saturation")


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


def quintic_move(start, rate, accel, goal, t0, duration, t, derivatives: bool = False):
    """Quintic set point from ``(start, rate, accel)`` at ``t0`` to ``goal`` at rest at
    ``t0 + duration``: continuous in position, velocity and acceleration at both ends.

    With ``rate = accel = 0`` it is ``minimum_jerk``. A re-planned move starts from the set
    point's current state, so the command the arm and the FDI model receive has no step or
    kink (a kink is an acceleration impulse that a mismatched model reproduces wrongly).

    Args:
      start, goal: (..., J) rad; rate: (..., J) rad/s; accel: (..., J) rad/s^2 at ``t0``.
      t0, duration: (...) s (duration > 0); t: (...) s.
      derivatives: also return the set point's velocity and acceleration.
    Returns:
      (..., J) set points in rad, or ``(v, v', v'')`` with ``derivatives``.
    """
    coeffs = quintic_coefficients(start, rate, accel, goal, duration)
    return quintic_eval(coeffs, t0, duration, t, derivatives)


def quintic_coefficients(start, rate, accel, goal, duration) -> tuple:
    """The coefficients ``(c0, ..., c5)`` (each (..., J), rad) of ``quintic_move`` in the
    normalised time ``s``: ``v = c0 + s (c1 + s (c2 + s (c3 + s (c4 + s c5))))``.

    Computed once per move (the simulator keeps them in its plan), not once per sample.
    Args as ``quintic_move``.
    """
    T = jnp.asarray(duration)[..., None]
    d = goal - start
    v = rate * T
    a = 0.5 * accel * T * T
    c3 = 10.0 * d - 6.0 * v - 3.0 * a
    c4 = -15.0 * d + 8.0 * v + 3.0 * a
    c5 = 6.0 * d - 3.0 * v - a
    return (start, v, a, c3, c4, c5)


def quintic_eval(coeffs: tuple, t0, duration, t, derivatives: bool = False, joints_first: bool = False):
    """Evaluates the quintic of ``quintic_coefficients`` at time ``t`` (see ``quintic_move``).

    ``joints_first``: the coefficients are (J, ...) and ``t0``, ``duration`` (...), the joint
    axis first (the simulator's lane layout, ``jaxfdi.sim.lanes``) instead of last."""
    c0, c1, c2, c3, c4, c5 = coeffs
    s = jnp.clip((t - t0) / duration, 0.0, 1.0)
    s = s if joints_first else s[..., None]
    pos = c0 + s * (c1 + s * (c2 + s * (c3 + s * (c4 + s * c5))))
    if not derivatives:
        return pos
    T = jnp.asarray(duration) if joints_first else jnp.asarray(duration)[..., None]
    vel = (c1 + s * (2.0 * c2 + s * (3.0 * c3 + s * (4.0 * c4 + s * 5.0 * c5)))) / T
    acc = (2.0 * c2 + s * (6.0 * c3 + s * (12.0 * c4 + s * 20.0 * c5))) / (T * T)
    # past the end the move rests at the goal
    done = s >= 1.0
    return pos, jnp.where(done, 0.0, vel), jnp.where(done, 0.0, acc)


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
