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
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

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


class Packing(NamedTuple):
    """Where each leaf of a pytree lies in its packed arrays (``pack``): static, hashable.
    ``places`` holds ``(array index, first row, leaf shape without the scenario axis)`` per
    leaf; ``dtypes`` the packed arrays' dtypes; ``lanes``: the leaves end with the scenario
    axis (the lane layout), else they are packed whole."""

    treedef: Any
    places: tuple
    dtypes: tuple
    lanes: bool


def packing(tree: Any, lanes: bool = True) -> Packing:
    """The ``Packing`` of a pytree of arrays or shape structs (``lanes``: the scenario axis
    last on every leaf)."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    dtypes = tuple(sorted({str(x.dtype) for x in leaves}))
    rows = dict.fromkeys(dtypes, 0)
    places = []
    for x in leaves:
        d, shape = str(x.dtype), tuple(x.shape[:-1] if lanes else x.shape)
        places.append((dtypes.index(d), rows[d], shape))
        rows[d] += int(np.prod(shape, dtype=np.int64))
    return Packing(treedef, tuple(places), dtypes, lanes)


def pack(tree: Any, layout: Packing) -> tuple:
    """A pytree as one array per dtype, (rows, B) in the lane layout, else (rows,): a program
    called many times takes a few arguments instead of every leaf (each leaf costs a call a
    few microseconds on the host, more while the devices keep the cores busy)."""
    leaves = jax.tree_util.tree_leaves(tree)
    flat = [x.reshape((-1, x.shape[-1]) if layout.lanes else -1) for x in leaves]
    return tuple(jnp.concatenate([x for x, p in zip(flat, layout.places) if p[0] == i], axis=0) for i in range(len(layout.dtypes)))


def unpack(arrays: tuple, layout: Packing) -> Any:
    """The inverse of ``pack``."""
    leaves = []
    for i, start, shape in layout.places:
        size = int(np.prod(shape, dtype=np.int64))
        leaves.append(arrays[i][start : start + size].reshape(shape + arrays[i].shape[1:]))
    return jax.tree_util.tree_unflatten(layout.treedef, leaves)
