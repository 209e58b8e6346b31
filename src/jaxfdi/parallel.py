"""Devices: how a batch is spread over them.

On CPU, XLA runs each fused kernel of the scan on a thread pool; for the small
per-sample kernels of this simulator the hand-off costs more than it gains (measured in
``benchmarks/bench_simulate.py``). It is faster to split the CPU into one host device per
core, run each kernel on one thread, and shard the scenario axis over the devices, so every
core steps its own slice of scenarios. ``configure_cpu()`` does that; it has to run before
JAX starts its backend (the CLI calls it first thing); the single-threaded kernels are
set up by ``import jaxfdi`` itself (see ``jaxfdi/__init__.py``). On GPUs and other accelerators the
same sharding spreads the batch over all local devices.
"""

from __future__ import annotations

import os
import warnings

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

SCENARIO_AXIS = "scenario"


def _backends_started() -> bool:
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):  # private API moved: assume started, stay safe
        return True


def configure_cpu(n_devices: int | None = None) -> bool:
    """Splits the host CPU into ``n_devices`` JAX devices (default: one per core) with
    single-threaded kernels. Call before any JAX computation.

    Returns True when the configuration was applied, False when JAX had already started
    (a warning says so and nothing changes). Does nothing to GPU or TPU backends.
    """
    if _backends_started():
        warnings.warn("jaxfdi.configure_cpu() called after JAX started; CPU layout left unchanged", stacklevel=2)
        return False
    n = n_devices if n_devices is not None else (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)
    if int(n) < 1:
        raise ValueError(f"n_devices must be >= 1, got {n_devices}")
    if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
        jax.config.update("jax_num_cpu_devices", int(n))
    return True


def scenario_mesh(devices=None) -> Mesh:
    """A 1-D mesh over ``devices`` (default: all local devices) along the scenario axis."""
    devices = jax.local_devices() if devices is None else devices
    return Mesh(np.asarray(devices), (SCENARIO_AXIS,))


def shard_scenarios(tree, mesh: Mesh):
    """Places a pytree with a leading scenario axis (divisible by the mesh size) on the mesh."""
    return jax.device_put(tree, NamedSharding(mesh, PartitionSpec(SCENARIO_AXIS)))


def pad_batch(tree, multiple: int):
    """Pads the leading axis to a multiple of ``multiple`` by repeating the last entry.

    Returns ``(padded_tree, original_size)``; padded rows are dropped after the run.
    """
    size = int(np.shape(jax.tree_util.tree_leaves(tree)[0])[0])
    extra = (-size) % multiple
    if extra == 0:
        return tree, size
    pad = lambda x: np.concatenate([np.asarray(x), np.repeat(np.asarray(x)[-1:], extra, axis=0)])  # noqa: E731
    return jax.tree_util.tree_map(pad, tree), size
