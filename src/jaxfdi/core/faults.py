"""The blocking fault of eq. 10-12: fault matrix ``K_D = diag(k)``, blocking positions.

``k_i = 0`` is a healthy actuator, ``k_i = 1`` a blocked one; values in between model a
partially sticking joint and keep everything differentiable in ``k``.
"""

from __future__ import annotations

import dataclasses
import itertools

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi._validation import as_float_array, check_range, check_within_limits, is_concrete, numeric_array


def fault_matrix(k: jax.Array) -> jax.Array:
    """``K_D = diag(k)``: (..., J) -> (..., J, J)."""
    k = jnp.asarray(k)
    n = k.shape[-1]
    return k[..., :, None] * jnp.broadcast_to(jnp.eye(n, dtype=k.dtype), k.shape + (n,))


def all_fault_matrices(n_joints: int = 3) -> np.ndarray:
    """All ``2**J`` binary fault vectors ``k`` as rows, (2**J, J), ordered by fault code.

    The fault code of ``k`` is ``sum_i k_i 2**i`` (joint 1 is bit 0), so row 0 is the
    fault-free case and the last row has every joint blocked.
    """
    rows = [tuple(reversed(bits)) for bits in itertools.product((0, 1), repeat=n_joints)]
    rows.sort(key=lambda r: sum(b << i for i, b in enumerate(r)))
    return np.asarray(rows, dtype=np.float64)


def fault_code(k) -> np.ndarray:
    """Integer fault code ``sum_i [k_i > 0] 2**i`` of fault vectors ``(..., J)``."""
    k = np.asarray(k)
    return np.sum((k > 0).astype(np.int64) << np.arange(k.shape[-1]), axis=-1)


def fault_label(k) -> str:
    """Human label of one fault vector, joints numbered from 1: ``'none'``, ``'J1'``, ``'J1+J3'``."""
    blocked = [f"J{i + 1}" for i, ki in enumerate(np.asarray(k)) if ki > 0]
    return "+".join(blocked) if blocked else "none"


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Lock:
    """Which joints are blocked and where, for the kinematic questions.

    Attributes:
      mask:   (..., J) bool, True where the joint is blocked (or a float ``k`` in [0, 1]).
      theta0: (..., J) blocking positions ``theta_i0`` in rad; ignored where not blocked.
    """

    mask: jax.Array
    theta0: jax.Array

    def __post_init__(self):
        if not is_concrete(self.mask, self.theta0):
            return
        mask = np.asarray(self.mask)
        if mask.dtype != np.bool_:
            k = as_float_array("lock.mask", mask)
            check_range("lock.mask", k, 0.0, 1.0)
        theta0 = as_float_array("lock.theta0", self.theta0)
        if theta0.shape != mask.shape:
            raise ValueError(f"lock.theta0 has shape {theta0.shape} but lock.mask has shape {mask.shape}")
        given = np.asarray(self.theta0)
        object.__setattr__(self, "mask", mask)
        # a float32 lock stays float32: its angles are checked against the limits with float32 headroom
        object.__setattr__(self, "theta0", given if given.dtype.kind == "f" else theta0)

    @classmethod
    def free(cls, n_joints: int = 3) -> Lock:
        """No joint blocked (zone 0)."""
        return cls(np.zeros(n_joints, bool), np.zeros(n_joints))

    @classmethod
    def from_joints(cls, blocked: dict[int, float], n_joints: int = 3) -> Lock:
        """From ``{joint number (1-based): blocking angle (rad)}``, e.g. ``{3: 0.0}``."""
        mask = np.zeros(n_joints, bool)
        theta0 = np.zeros(n_joints)
        for joint, angle in blocked.items():
            if not (isinstance(joint, (int, np.integer)) and 1 <= joint <= n_joints):
                raise ValueError(f"lock joint must be an integer in [1, {n_joints}], got {joint!r}")
            mask[joint - 1] = True
            theta0[joint - 1] = angle
        return cls(mask, theta0)

    @property
    def k(self) -> jax.Array:
        """The diagonal of ``K_D`` as floats, (..., J)."""
        return jnp.asarray(self.mask).astype(jnp.result_type(float))


def validate_lock(arm, lock: Lock) -> None:
    """Checks a concrete lock against an arm: joint count and blocking angles in the limits."""
    if not is_concrete(lock.mask, lock.theta0):
        return
    n = arm.n_joints
    if np.shape(lock.mask)[-1] != n:
        raise ValueError(f"lock has {np.shape(lock.mask)[-1]} joints but the arm has {n}")
    given = numeric_array("lock.theta0", lock.theta0)
    theta0 = np.where(np.asarray(lock.mask) > 0, given, np.asarray(arm.lower)).astype(given.dtype if given.dtype.kind == "f" else np.float64)
    check_within_limits("lock.theta0 (blocking position)", theta0, arm.lower, arm.upper)  # with the dtype's headroom


def blocked_command(theta: jax.Array, lock: Lock) -> jax.Array:
    """The real joint command of eq. 11: ``Theta_r = (I - K_D) theta + K_D theta_0``.

    Args:
      theta: (..., J) commanded joint angles in rad.
      lock:  the fault matrix diagonal (``lock.mask``) and blocking positions.
    Returns:
      (..., J) angles the joints really take, in rad.
    """
    theta = jnp.asarray(theta)
    k = jnp.asarray(lock.mask).astype(theta.dtype if jnp.issubdtype(theta.dtype, jnp.floating) else float)
    theta0 = jnp.asarray(lock.theta0, k.dtype)
    shape = jnp.broadcast_shapes(theta.shape, k.shape, theta0.shape)  # a lock (J,) holds for every command row
    theta, k, theta0 = (jnp.broadcast_to(x, shape) for x in (theta, k, theta0))
    return (1 - k) * theta + k * theta0


PARTIAL_MODELS = ("sticking", "mix")


def fault_level(k, t, start, clear, ramp):
    """The fault level ``k`` active at time ``t`` (s) on each joint, (J,).

    A joint's fault starts at ``start`` (J,) s, clears at ``clear`` (J,) s (``inf``: never;
    a jam that comes and goes) and, incipient, ramps linearly from 0 to ``k`` over ``ramp``
    (J,) s (0: abrupt).
    """
    on = (t >= start) & (t < clear)
    # ramp 0 gives a full level from the start sample (no division by zero under where)
    frac = jnp.where(ramp > 0, jnp.clip((t - start) / jnp.where(ramp > 0, ramp, 1.0), 0.0, 1.0), 1.0)
    return jnp.where(on, k * frac, 0.0)
