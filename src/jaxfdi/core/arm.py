"""The planar poly-articulated arm: link lengths, joint limits, forward kinematics.

Angles are relative (``theta_2`` is measured from link 1), in radians; lengths in metres.
Joints are numbered 1..J where people read them and indexed 0..J-1 in arrays.
All functions broadcast over leading axes: ``theta: (..., J)``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi import fastmath
from jaxfdi._validation import as_float_array, check_range, is_concrete, numeric_array

DEFAULT_LENGTHS = (1.0, 0.8, 0.6)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Arm:
    """A planar serial arm with revolute joints.

    Attributes:
      lengths: (J,) link lengths l_i in m, > 0.
      lower:   (J,) lower joint limits in rad.
      upper:   (J,) upper joint limits in rad, ``lower <= upper``.

    ``Arm()`` is the default arm: ``l = (1.0, 0.8, 0.6)`` m, every joint in
    ``[0, pi/2]``. Concrete values are checked on construction (``ValueError`` naming the
    field); traced values (inside ``jit``/``vmap``) pass through unchecked.
    """

    lengths: jax.Array = DEFAULT_LENGTHS
    lower: jax.Array = (0.0, 0.0, 0.0)
    upper: jax.Array = (np.pi / 2, np.pi / 2, np.pi / 2)

    def __post_init__(self):
        if not is_concrete(self.lengths, self.lower, self.upper):
            return
        lengths = as_float_array("arm.lengths", self.lengths)
        if lengths.ndim != 1 or lengths.size == 0:
            raise ValueError(f"arm.lengths must be a non-empty 1-D sequence, got shape {lengths.shape}")
        n = lengths.shape[0]
        lower = as_float_array("arm.lower", np.broadcast_to(self.lower, (n,)) if np.ndim(self.lower) == 0 else self.lower, (n,))
        upper = as_float_array("arm.upper", np.broadcast_to(self.upper, (n,)) if np.ndim(self.upper) == 0 else self.upper, (n,))
        check_range("arm.lengths", lengths, 0.0, None, lo_open=True, unit="m")
        if np.any(lower > upper):
            j = int(np.argmax(lower > upper))
            raise ValueError(f"arm limits: joint {j + 1} has lower {lower[j]:.6g} > upper {upper[j]:.6g} rad (need lower <= upper)")
        check_range("arm.lower", lower, -2 * np.pi, 2 * np.pi, unit="rad")
        check_range("arm.upper", upper, -2 * np.pi, 2 * np.pi, unit="rad")
        object.__setattr__(self, "lengths", lengths)
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)

    @property
    def n_joints(self) -> int:
        return int(np.shape(self.lengths)[-1])

    @property
    def reach(self) -> float:
        """Sum of the link lengths (m), an upper bound of the tip's distance from the base."""
        return float(np.sum(np.asarray(self.lengths)))


def absolute_angles(theta: jax.Array) -> jax.Array:
    """``phi_i = theta_1 + ... + theta_i``: (..., J) -> (..., J)."""
    return jnp.cumsum(theta, axis=-1)


def joint_positions(arm: Arm, theta: jax.Array) -> jax.Array:
    """Base, joint and tip positions, (..., J) -> (..., J + 1, 2) in m.

    Row 0 is the base (origin), row i the position of joint i+1, row J the tip T.
    """
    theta = joint_angles(arm, theta)
    lengths = jnp.asarray(arm.lengths, dtype=theta.dtype)
    phi = absolute_angles(theta)
    lengths = jnp.broadcast_to(lengths, phi.shape)  # (J,) over the batch
    steps = jnp.stack([lengths * jnp.cos(phi), lengths * jnp.sin(phi)], axis=-1)
    points = jnp.cumsum(steps, axis=-2)
    base = jnp.zeros(points.shape[:-2] + (1, 2), points.dtype)
    return jnp.concatenate([base, points], axis=-2)


def joint_angles(arm: Arm, theta) -> jax.Array:
    """``theta`` as an array of shape (..., J) for ``arm`` (static shape check, so it holds
    under tracing too; concrete values must be real numbers)."""
    if is_concrete(theta):
        numeric_array("theta", theta)
    theta = jnp.asarray(theta)
    if theta.ndim < 1 or theta.shape[-1] != arm.n_joints:
        raise ValueError(f"theta must have shape (..., {arm.n_joints}) (one angle per joint of the arm), got {theta.shape}")
    return theta


def forward_kinematics(arm: Arm, theta: jax.Array) -> jax.Array:
    """Tip position ``T = sum_i l_i (cos phi_i, sin phi_i)``: (..., J) -> (..., 2) in m."""
    theta = joint_angles(arm, theta)
    lengths = jnp.asarray(arm.lengths, dtype=theta.dtype)
    phi = absolute_angles(theta)
    lengths = jnp.broadcast_to(lengths, phi.shape)  # (J,) over the batch
    return jnp.stack([jnp.sum(lengths * jnp.cos(phi), -1), jnp.sum(lengths * jnp.sin(phi), -1)], axis=-1)


def jacobian(arm: Arm, theta: jax.Array) -> jax.Array:
    """Tip Jacobian ``dT/dtheta``: (..., J) -> (..., 2, J) in m/rad.

    Column i is the tip velocity for a unit rate of joint i: ``ez x (T - p_i)``.
    """
    return tip_and_jacobian(arm, theta)[1]


def turns_onto(points: jax.Array, target: jax.Array) -> jax.Array:
    """The angle (J,) in rad each joint alone would have to turn by to bring the tip onto
    ``target`` (2,) m, from the arm's ``joint_positions`` ``points`` (J + 1, 2) m: the
    signed angle at joint ``i`` from ``T - p_i`` to ``target - p_i``. Exact where only that
    joint's angle is wrong (a faulty encoder ``i`` under a healthy gripper sensor: the
    reading plus this angle is the true one); noise in ``target`` of ``sigma`` m gives about
    ``sigma / |T - p_i|`` rad."""
    a = points[-1:, :] - points[:-1, :]  # (J, 2): tip - joint i
    d = target[None, :] - points[:-1, :]
    # fastmath: XLA's CPU atan2 is a library call per number, which inside the simulator's step
    # cost more than the rest of the virtual encoders (docs/performance.md)
    return fastmath.atan2(a[:, 0] * d[:, 1] - a[:, 1] * d[:, 0], a[:, 0] * d[:, 0] + a[:, 1] * d[:, 1])


def tip_and_jacobian(arm: Arm, theta: jax.Array):
    """``(T (..., 2), dT/dtheta (..., 2, J))`` from one set of joint positions."""
    return tip_and_jacobian_of(joint_positions(arm, theta))


def tip_and_jacobian_of(points: jax.Array):
    """``tip_and_jacobian`` from the ``joint_positions`` ``points`` (..., J + 1, 2) m."""
    lever = points[..., -1:, :] - points[..., :-1, :]  # (..., J, 2): tip - joint i
    return points[..., -1, :], jnp.stack([-lever[..., 1], lever[..., 0]], axis=-2)
