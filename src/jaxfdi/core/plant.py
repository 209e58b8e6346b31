"""Joint actuator models (eq. 8) and their exact zero-order-hold discretisation.

A joint is a single-input LTI system ``x' = A x + b u``, ``y = x[0]`` (the joint angle
is state 0). The default is the DC servo ``theta' = omega``, ``omega' = (-omega + K u)/tau``.
Discretisation is done once, on the host, in float64: ``exp([[A, b], [0, 0]] Ts)``
(closed form for the servo), never by Euler steps.

``plant_step(coeffs, x, u, k)`` advances every joint one sample with the blocking fault of
eq. 10-12 applied; ``jaxfdi.plants`` puts it, or the coupled rigid arm of
``jaxfdi.dynamics``, behind the simulator's step.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from jaxfdi._validation import as_float_array, check_positive, check_range

DEFAULT_TAU = (0.05, 0.04, 0.03)  # s, mechanical time constants


DEFAULT_GAIN = (1.0, 1.2, 1.5)  # rad/s/V, velocity gains


DEFAULT_DT = 1e-3  # s, sample time Ts


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class JointModel:
    """Discrete-time joint models, one per joint: ``x_{n+1} = a x_n + b u_n``, ``y = x[0]``.

    Attributes:
      a: (..., J, n, n) state matrices (dimensionless).
      b: (..., J, n) input vectors (state units per volt).
    """

    a: jax.Array
    b: jax.Array

    @property
    def order(self) -> int:
        return int(np.shape(self.b)[-1])


def servo_matrices(tau, gain) -> tuple[np.ndarray, np.ndarray]:
    """Continuous DC-servo matrices ``A (..., 2, 2)``, ``b (..., 2)`` for state ``(theta, omega)``."""
    tau = np.asarray(tau, np.float64)
    gain = np.asarray(gain, np.float64)
    shape = np.broadcast_shapes(tau.shape, gain.shape)
    a = np.zeros(shape + (2, 2))
    a[..., 0, 1] = 1.0
    a[..., 1, 1] = -1.0 / tau
    b = np.zeros(shape + (2,))
    b[..., 1] = gain / tau
    return a, b


def zoh(a, b, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation of ``x' = a x + b u`` at sample time ``dt`` (float64, host).

    Args:
      a: (..., n, n) continuous state matrices (1/s).
      b: (..., n) continuous input vectors.
      dt: sample time in s.
    Returns:
      ``(a_d (..., n, n), b_d (..., n))`` from the exponential of the augmented matrix.
    """
    dt = check_positive("dt (sample time)", dt)
    a = as_float_array("joint model A", a)
    b = as_float_array("joint model b", b)
    n = a.shape[-1]
    if a.shape[-2:] != (n, n) or b.shape[-1] != n:
        raise ValueError(f"joint model shapes do not fit: A {a.shape}, b {b.shape} (need (..., n, n) and (..., n))")
    shape = np.broadcast_shapes(a.shape[:-2], b.shape[:-1])
    aug = np.zeros(shape + (n + 1, n + 1))
    aug[..., :n, :n] = a
    aug[..., :n, n] = b
    e = scipy.linalg.expm(aug * dt)
    return e[..., :n, :n], e[..., :n, n]


def servo_zoh(tau, gain, dt: float) -> JointModel:
    """Closed-form exact ZOH of the DC servo (same result as ``zoh``, vectorised, float64).

    Args:
      tau: (...,) time constants in s, > 0.
      gain: (...,) velocity gains in rad/s/V, > 0.
      dt: sample time in s.
    Returns:
      ``JointModel`` with ``a (..., 2, 2)``, ``b (..., 2)``.
    """
    dt = check_positive("dt (sample time)", dt)
    tau = as_float_array("plant tau", tau)
    gain = as_float_array("plant gain", gain)
    check_range("plant tau", tau, 0.0, None, lo_open=True, unit="s")
    check_range("plant gain", gain, 0.0, None, lo_open=True, unit="rad/s per V")
    tau, gain = np.broadcast_arrays(tau, gain)
    decay = np.exp(-dt / tau)
    one_minus = -np.expm1(-dt / tau)
    a = np.zeros(tau.shape + (2, 2))
    a[..., 0, 0] = 1.0
    a[..., 0, 1] = tau * one_minus
    a[..., 1, 1] = decay
    b = np.stack([gain * (dt - tau * one_minus), gain * one_minus], axis=-1)
    return JointModel(a, b)


def lti_joints(a, b, c, dt: float) -> JointModel:
    """Any user LTI joint model ``(A, b, c)``, discretised exactly at ``dt``.

    ``c`` must pick one state as the joint angle (a unit vector); that state is moved to
    position 0 so the blocking fault can hold it while zeroing the others.

    Args:
      a: (..., J, n, n), b: (..., J, n), c: (J, n) or (n,) continuous-time matrices.
    """
    a = as_float_array("joint model A", a)
    b = as_float_array("joint model b", b)
    c = as_float_array("joint model c", c)
    n = a.shape[-1]
    c2 = np.broadcast_to(c, a.shape[:-2] + (n,)) if c.ndim == 1 else c
    ones = np.isclose(c2, 1.0)
    if not (np.all(ones.sum(-1) == 1) and np.all(np.isclose(c2, 0.0) | ones)):
        raise ValueError("joint model c must select the joint angle as one state (a unit vector like (1, 0))")
    idx = np.argmax(ones, axis=-1)
    if np.any(idx != idx.reshape(-1)[0]):
        raise ValueError("joint model c must select the same state index for every joint")
    i = int(idx.reshape(-1)[0])
    perm = [i] + [j for j in range(n) if j != i]
    a = a[..., perm, :][..., :, perm]
    b = b[..., perm]
    ad, bd = zoh(a, b, dt)
    return JointModel(ad, bd)


def split(model: JointModel):
    """Per-coefficient views ``(a[i][j], b[i])``, each (..., J), taken once outside the scan."""
    n = model.order
    a = jnp.asarray(model.a)
    b = jnp.asarray(model.b)
    return tuple(tuple(a[..., i, j] for j in range(n)) for i in range(n)), tuple(b[..., i] for i in range(n))


def _affine(coeffs, x, u):
    """``a x + b u`` written element-wise on state components.

    Args:
      coeffs: ``split(model)``; x: tuple of n arrays (J,) (x[0] is the angle); u: (J,) V.
    Tiny (2, 2) products inside a vmapped scan are slow on CPU, and so are strided
    (J, n) layouts; separate component arrays fuse into one vectorised loop.
    """
    a, b = coeffs
    return tuple(sum((a[i][j] * x[j] for j in range(len(x))), b[i] * u) for i in range(len(x)))


def model_step(coeffs, x, u):
    """Healthy joint step ``x_{n+1} = a x_n + b u_n`` on split coefficients (see ``split``)."""
    return _affine(coeffs, x, u)


def plant_step(coeffs, x, u, k):
    """Joint step with the blocking fault (eq. 10-12 in state form).

    ``x_{n+1} = (1 - k) (a x_n + b u_n) + k (theta_n, 0, ...)``: a fully blocked joint
    (``k = 1``) keeps its angle and loses its velocity.

    Args:
      coeffs: ``split(model)`` of the real plant.
      x: tuple of n state components, each (J,); u: (J,) commands in V;
      k: (J,) active fault level in [0, 1].
    """
    free = _affine(coeffs, x, u)
    return ((1 - k) * free[0] + k * x[0],) + tuple((1 - k) * c for c in free[1:])
