"""Sensors (section 5): joint encoders and the gripper position, with Gaussian noise and
sensor faults (bias, stuck reading, drift; a gripper bias).

Noise is drawn inside the scan from a counter-based generator: a uint32 hash of
``(seed, sample, channel)`` turned into normals by Box-Muller. It needs no state in the
carry, gives the same numbers in streamed and recorded runs and in any batch order, and
costs a few integer operations per number (``jax.random`` would dominate the step on CPU).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

# Chris Wellons' "lowbias32" integer hash constants (public domain).
_M1 = np.uint32(0x21F0AAAD)


_M2 = np.uint32(0x735A2D97)


_GOLDEN = np.uint32(0x9E3779B9)


ENCODER_CHANNELS = 0  # channels 0..J-1 are the encoders


GRIPPER_CHANNELS = 8  # channels 8, 9 are the gripper x, y


def mix32(x):
    """Bijective avalanche hash of uint32 arrays (works on jax and numpy arrays alike)."""
    x = x ^ (x >> 16)
    x = x * _M1
    x = x ^ (x >> 15)
    x = x * _M2
    x = x ^ (x >> 15)
    return x


def stream_key(seed) -> jnp.ndarray:
    """Per-scenario stream key from an integer seed: () uint32."""
    return mix32(jnp.asarray(seed).astype(jnp.uint32) ^ _GOLDEN)


def _uniform(key, sample, channel, dtype):
    """Uniform in (0, 1) with 24 random bits, from ``mix32(mix32(key + sample G) + channel M2)``."""
    h = mix32(mix32(key + jnp.asarray(sample).astype(jnp.uint32) * _GOLDEN) + channel * _M2)
    return ((h >> 8).astype(dtype) + 0.5) * dtype(2.0**-24)


def _cos_sin_turn(u):
    """``(cos, sin)`` of ``2 pi (u - 1/2)`` for ``u`` in [0, 1), by polynomials.

    XLA's CPU ``cos``/``sin`` are costly scalar library calls (general range reduction;
    docs/performance.md); here the argument is bounded, so Taylor series of the half angle
    (|x| <= pi/2, error < 6e-8) and the double-angle formulas do it in a few fused multiply-adds.
    """
    x = (u - 0.5) * np.pi  # half of the angle in [-pi, pi)
    x2 = x * x
    s = x * (1 + x2 * (-1 / 6 + x2 * (1 / 120 + x2 * (-1 / 5040 + x2 * (1 / 362880 + x2 * (-1 / 39916800))))))
    c = 1 + x2 * (-1 / 2 + x2 * (1 / 24 + x2 * (-1 / 720 + x2 * (1 / 40320 + x2 * (-1 / 3628800 + x2 / 479001600)))))
    return c * c - s * s, 2 * s * c


def normals(key, sample, first_channel: int, count: int, dtype=jnp.float32):
    """``count`` standard normals for one scenario at one sample: (count,); for keys of shape
    (B,) (the lane layout) one column per scenario, (count, B).

    Channel ``c = first_channel + i`` draws two uniforms (counters ``2c``, ``2c + 1``) and
    takes the cosine branch of Box-Muller, ``sqrt(-2 ln u1) cos(2 pi (u2 - 1/2))``. The sine
    branch is dropped on purpose: one normal per lane keeps every operation on plain
    (count,) vectors, with no interleaving, so the whole draw fuses into the step.
    """
    dtype = jnp.dtype(dtype).type
    ch = (jnp.arange(count, dtype=jnp.uint32) + np.uint32(first_channel)) * np.uint32(2)
    ch = ch.reshape((count,) + (1,) * jnp.ndim(key))
    u1 = _uniform(key, sample, ch, dtype)
    u2 = _uniform(key, sample, ch + np.uint32(1), dtype)
    c, _ = _cos_sin_turn(u2)
    return jnp.sqrt(-2.0 * jnp.log(u1)) * c


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SensorFaults:
    """Faults of the sensors of one scenario (a batch: every field with a leading axis ``B``).

    Encoder channel ``i`` reads, from its onset on, ``theta_i + bias_i + drift_i (t - onset_i)``,
    or, where ``stuck_i``, the true angle at its onset forever.

    Attributes:
      onset: (J,) encoder fault onset in s (``inf``: healthy encoder).
      bias: (J,) step offset in rad.
      drift: (J,) drift rate in rad/s (a ramp from the onset).
      stuck: (J,) bool, the reading freezes at its onset.
      gripper_onset: () onset of the gripper-sensor fault in s (``inf``: healthy).
      gripper_bias: (2,) offset of the measured gripper position (x, y) in m.
    """

    onset: jax.Array
    bias: jax.Array
    drift: jax.Array
    stuck: jax.Array
    gripper_onset: jax.Array
    gripper_bias: jax.Array

    @classmethod
    def healthy(cls, n_joints: int = 3, batch: tuple = ()) -> SensorFaults:
        """No sensor fault (numpy arrays with leading axes ``batch``)."""
        j = batch + (n_joints,)
        return cls(
            onset=np.full(j, np.inf),
            bias=np.zeros(j),
            drift=np.zeros(j),
            stuck=np.zeros(j, bool),
            gripper_onset=np.full(batch, np.inf),
            gripper_bias=np.zeros(batch + (2,)),
        )


def sensor_fault_active(faults: SensorFaults):
    """(J,) encoders whose fault does something (a bias, a drift or a stuck reading); numpy or
    jax arrays."""
    return (faults.bias != 0) | (faults.drift != 0) | faults.stuck


def encoder_reading(faults: SensorFaults, t, theta, held):
    """Encoder readings (J,) at time ``t`` for true angles ``theta (J,)`` without noise;
    ``held (J,)`` is the true angle at each encoder's onset (what a stuck encoder shows)."""
    on = t >= faults.onset
    faulty = theta + faults.bias + faults.drift * jnp.where(on, t - faults.onset, 0.0)  # no inf * 0
    return jnp.where(on, jnp.where(faults.stuck, held, faulty), theta)


def gripper_offset(faults: SensorFaults, t):
    """Offset (2,) in m of the gripper sensor at time ``t``."""
    return jnp.where(t >= faults.gripper_onset, faults.gripper_bias, 0.0)
