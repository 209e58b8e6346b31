"""The tuner's parametrisation: every tuned number in unconstrained form (positive numbers in
log space, numbers inside an interval through a logit), and ``SimParams`` rebuilt from them.

What is tuned depends on the residual generator (``SimParams.generator``): the observer's
gains ``K_R``, ``K_I`` and the adaptive-threshold gain ``a``; the momentum observer's ``K_O``
and ``a``; the Kalman filter's noise variances and forgetting factor; the IMM bank's variances
and switch probability; the parity window and ``a``. The transforms keep every value inside
its allowed range, so no iterate is ever refused (``K_O dt`` stays in (0, 1): the momentum
residual stable and monotone).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi.residuals import ObserverSettings, generator_class, generator_names
from jaxfdi.sim.params import SimParams, with_values

# the observer's tuned parameters
TRAINABLE = tuple(ObserverSettings.trainable)

# numbers in (0, 1) through a logit ("logit"); the adaptive-threshold gain kept inside
# (EFFORT_FLOOR, 1 - EFFORT_FLOOR) ("logit_floored", so that a gain starting at 0 can move);
# k_o through the logit of k_o dt ("logit_dt"); positive numbers in log space ("log")
EFFORT_FLOOR = 1e-3
TRANSFORMS = ("log", "logit", "logit_floored", "logit_dt")


def trainable_of(name: str) -> dict:
    """Generator ``name``'s tuned parameters by default: name -> transform (``TRANSFORMS``;
    ``effort_gain`` as ``logit_floored``)."""
    return {k: "logit_floored" if k == "effort_gain" else t for k, t in generator_class(name).trainable.items()}


def all_trainable() -> tuple:
    """Every parameter some registered generator tunes."""
    return tuple(dict.fromkeys(k for name in generator_names() for k in generator_class(name).trainable))


def trainable_for(params: SimParams) -> tuple:
    """The default tuned parameters of ``params``'s generator."""
    return tuple(trainable_of(params.generator.name))


def check_trainable(params: SimParams, trainable) -> tuple:
    """``trainable`` (None: the generator's default) as a tuple of parameters of ``params``'s
    generator (``ValueError`` naming the allowed ones)."""
    allowed = trainable_for(params)
    if trainable is None:
        return allowed
    trainable = tuple(trainable)
    if not trainable or not set(trainable) <= set(allowed):
        raise ValueError(f"trainable must be a non-empty subset of {allowed} for the {params.generator.name!r} generator, got {trainable}")
    return trainable


def residual_scale(params: SimParams) -> float:
    """The size of ``params``'s residual relative to ``x_c1`` (the ratio of the generators'
    default thresholds): the sigmoid temperatures, given in V for ``x_c1``, are scaled by it."""
    return float(np.mean(type(params.generator).threshold)) / float(np.mean(ObserverSettings.threshold))


def _group(params: SimParams, name: str):
    """The ``SimParams`` group that holds the tuned parameter ``name``: the generator's own
    fields first, then the groups of ``SimParams``."""
    for group in ("generator", "observer", "detector", "controller", "diagnosis"):
        if name in {f.name for f in dataclasses.fields(getattr(params, group))}:
            return group
    raise ValueError(f"{name!r} is not a tuned parameter of {type(params.generator).__name__} or SimParams")


def current_values(base: SimParams) -> dict:
    """The tuned numbers of ``base``'s generator as float64 arrays ((J,) or ())."""
    return {k: np.asarray(getattr(getattr(base, _group(base, k)), k), np.float64) for k in trainable_for(base)}


def _logit(x):
    return jnp.log(x) - jnp.log1p(-x)


def to_log(params: SimParams) -> dict:
    """The tuned parameters of ``params`` in unconstrained form (``trainable_of``): ``log`` of
    the positive numbers, ``logit`` of those in (0, 1) (``a`` floored at ``EFFORT_FLOOR``),
    ``logit(k_o dt)``."""
    transforms = trainable_of(params.generator.name)
    out = {}
    for k, v in current_values(params).items():
        v, t = jnp.asarray(v), transforms[k]
        if t == "logit_floored":
            out[k] = _logit(jnp.clip(v, EFFORT_FLOOR, 1.0 - EFFORT_FLOOR))
        elif t == "logit":
            out[k] = _logit(v)
        elif t == "logit_dt":
            out[k] = _logit(v * jnp.asarray(params.dt))
        else:
            out[k] = jnp.log(v)
    return out


def natural(base: SimParams, log_params: dict) -> dict:
    """``to_log``'s inverse on the numbers of ``base``'s generator, for the keys present
    (traceable)."""
    transforms = trainable_of(base.generator.name)
    dt = base.dt if isinstance(base.dt, jax.Array) else float(base.dt)  # a host number stays weakly typed
    out = {}
    for k, v in log_params.items():
        t = transforms[k]
        if t in ("logit", "logit_floored"):
            out[k] = jax.nn.sigmoid(v)
        elif t == "logit_dt":
            out[k] = jax.nn.sigmoid(v) / dt
        else:
            out[k] = jnp.exp(v)
    return out


def with_natural(base: SimParams, values: dict) -> SimParams:
    """``base`` with the tuned numbers in ``values`` (natural units, may be traced) replaced."""
    groups = {}
    for k, v in values.items():
        groups.setdefault(_group(base, k), {})[k] = v
    return dataclasses.replace(base, **{g: dataclasses.replace(getattr(base, g), **kv) for g, kv in groups.items()})


def from_log(base: SimParams, log_params: dict) -> SimParams:
    """``base`` with those of its tuned parameters that ``log_params`` holds (``to_log``
    form) replaced."""
    return with_natural(base, natural(base, log_params))


def with_threshold(params: SimParams, threshold) -> SimParams:
    """``params`` with the thresholds ``h`` (the residual's unit, (J,), may be traced) replaced."""
    return dataclasses.replace(params, detector=dataclasses.replace(params.detector, threshold=threshold))


def with_gains(base: SimParams, k_r, k_i, threshold, effort_gain=None) -> SimParams:
    """``base`` with new concrete gains, thresholds and (unless None) adaptive-threshold
    gains (each broadcast to (J,), float64)."""
    extra = {} if effort_gain is None else dict(effort_gain=effort_gain)
    return with_values(base, k_r=k_r, k_i=k_i, threshold=threshold, **extra)


def with_tuned(base: SimParams, values: dict, threshold) -> SimParams:
    """``base`` with concrete tuned numbers ``values`` (natural units) and thresholds, float64,
    checked (``check_params``)."""
    params = with_natural(
        base, {k: np.broadcast_to(np.asarray(v, np.float64), np.shape(getattr(getattr(base, _group(base, k)), k))).copy() for k, v in values.items()}
    )
    return with_values(params, threshold=threshold)
