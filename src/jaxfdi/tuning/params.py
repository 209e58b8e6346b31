"""The tuner's parametrisation: gains in log space (the effort gain through a logit), and
``SimParams`` rebuilt from new gains and thresholds.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi.sim.types import SimParams, with_values

TRAINABLE = ("k_r", "k_i", "effort_gain")


# the adaptive-threshold gain is optimised as a logit, kept inside (EFFORT_FLOOR, 1)
EFFORT_FLOOR = 1e-3


def to_log(params: SimParams) -> dict:
    """The tuned parameters of ``params`` in unconstrained form, each (J,): ``log K_R``,
    ``log K_I`` and ``logit a`` of the adaptive-threshold gain (``a`` floored at ``EFFORT_FLOOR``)."""
    a = jnp.clip(jnp.asarray(params.detector.effort_gain), EFFORT_FLOOR, 1.0 - EFFORT_FLOOR)
    return dict(k_r=jnp.log(jnp.asarray(params.observer.k_r)), k_i=jnp.log(jnp.asarray(params.observer.k_i)), effort_gain=jnp.log(a) - jnp.log1p(-a))


def natural(log_params: dict) -> dict:
    """``to_log``'s inverse on the numbers, for the keys present (traceable)."""
    inverse = dict(k_r=jnp.exp, k_i=jnp.exp, effort_gain=jax.nn.sigmoid)
    return {k: inverse[k](v) for k, v in log_params.items()}


def current_values(base: SimParams) -> dict:
    """The ``TRAINABLE`` numbers of ``base`` as float64 arrays (J,)."""
    return dict(
        k_r=np.asarray(base.observer.k_r, np.float64),
        k_i=np.asarray(base.observer.k_i, np.float64),
        effort_gain=np.asarray(base.detector.effort_gain, np.float64),
    )


def from_log(base: SimParams, log_params: dict) -> SimParams:
    """``base`` with those of ``K_R``, ``K_I`` (V/rad, V/(rad s)) and ``a`` that ``log_params``
    holds (``to_log`` form) replaced."""
    nat = natural(log_params)
    obs = dataclasses.replace(base.observer, k_r=nat.get("k_r", base.observer.k_r), k_i=nat.get("k_i", base.observer.k_i))
    det = dataclasses.replace(base.detector, effort_gain=nat.get("effort_gain", base.detector.effort_gain))
    return dataclasses.replace(base, observer=obs, detector=det)


def with_threshold(params: SimParams, threshold) -> SimParams:
    """``params`` with the thresholds ``h`` (V, (J,), may be traced) replaced."""
    return dataclasses.replace(params, detector=dataclasses.replace(params.detector, threshold=threshold))


def with_gains(base: SimParams, k_r, k_i, threshold, effort_gain=None) -> SimParams:
    """``base`` with new concrete gains, thresholds and (unless None) adaptive-threshold
    gains (each broadcast to (J,), float64)."""
    extra = {} if effort_gain is None else dict(effort_gain=effort_gain)
    return with_values(base, k_r=k_r, k_i=k_i, threshold=threshold, **extra)
