"""The lane layout of a batch inside the scan: the scenario axis last.

XLA's CPU code vectorises an element-wise loop over an array's minor (last) axis. The vmapped
(B, J) layout has the few joints minor, so every update of the carry compiles to a scalar loop
over the scenarios with the joints unrolled. Inside the scan the simulator therefore keeps each
batched array with the scenario axis last, (J, B) or (..., B), and calls the one-scenario step
on them directly: the step's element-wise code broadcasts a per-scenario scalar (B,) against
(J, B) as it broadcasts () against (J,) for one scenario, and per-joint parameters become
(J, 1) columns (``lane_params``). The parts written for one scenario only (the rigid arm, the
filters, the gripper's kinematics) run under ``lane_map``, a ``vmap`` over the last axis.
Measured in ``docs/performance.md``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from jaxfdi.sim.params import SimParams


def to_lanes(tree: Any) -> Any:
    """A batch pytree (leading scenario axis on every leaf) with the scenario axis moved last."""
    return jax.tree_util.tree_map(lambda x: jnp.moveaxis(x, 0, -1), tree)


def from_lanes(tree: Any) -> Any:
    """The inverse of ``to_lanes``: the scenario axis back in front."""
    return jax.tree_util.tree_map(lambda x: jnp.moveaxis(x, -1, 0), tree)


def lane_map(f: Callable[..., Any], *args: Any) -> Any:
    """``f`` of one scenario over arguments in the lane layout (scenario axis last on every
    leaf); returns its outputs in the lane layout."""
    return jax.vmap(f, in_axes=-1, out_axes=-1)(*args)


def columns(tree: Any) -> Any:
    """Per-joint leaves of one scenario's shape (J,) as (J, 1) columns, which broadcast against
    (J, B) lanes."""
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x)[:, None], tree)


def lane_params(params: SimParams) -> SimParams:
    """``SimParams`` whose per-joint gains the step uses directly (controller, observer gains,
    detector thresholds and effort gains, each (J,)) as ``columns``."""
    obs, det = params.observer, params.detector
    k_r, k_i, threshold, effort_gain = columns((obs.k_r, obs.k_i, det.threshold, det.effort_gain))
    return dataclasses.replace(
        params,
        controller=columns(params.controller),
        observer=dataclasses.replace(obs, k_r=k_r, k_i=k_i),
        detector=dataclasses.replace(det, threshold=threshold, effort_gain=effort_gain),
    )
