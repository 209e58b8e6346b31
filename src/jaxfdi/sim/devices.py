"""Devices: how a batch is spread over them.

On CPU the fast set-up is one host device per core, single-threaded kernels, and the scenario
axis sharded over the devices; ``configure_cpu()`` sets it up and must run before JAX starts
its backend (importing jaxfdi changes nothing). That set-up lives in ``jaxfdi.cores`` (layer 1,
so the kinematics can use it too); its names are re-exported here. On accelerators the same
sharding spreads the batch over all local devices; ``init_distributed`` joins several hosts.
"""

from __future__ import annotations

import os
import platform
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxfdi.cores import CPU_FLAGS as CPU_FLAGS  # re-exported: the CPU set-up lives in jaxfdi.cores
from jaxfdi.cores import backends_started as backends_started
from jaxfdi.cores import configure_cpu as configure_cpu
from jaxfdi.cores import cpu_configured as cpu_configured
from jaxfdi.cores import use_all_cores as use_all_cores
from jaxfdi.fusion import EMITTERS, SIMULATOR, Layout

SCENARIO_AXIS = "scenario"


# ``CPU_FLAGS`` picks the classic fusion emitters for every program; the simulator's scan is
# compiled with XLA's fusion emitters instead (``Layout.emitters``): on its lanes they run
# faster, as the classic ones let LLVM fall back to scalar code wherever a kernel updates a
# carry array in place (docs/performance.md). Compiler options of one program, CPU only.


def scan_options(devices: Sequence[jax.Device], layout: Layout = SIMULATOR) -> dict:
    """The compiler options of the simulator's program on CPU ``devices`` (none elsewhere):
    the emitters of ``layout`` (``jaxfdi.fusion.Layout``). ``JAXFDI_KEEP_XLA_FLAGS`` (read
    here, on every call: the options are part of the compiled program's cache key) leaves
    XLA's choice of emitters alone."""
    if os.environ.get("JAXFDI_KEEP_XLA_FLAGS") or not all(d.platform == "cpu" for d in devices):
        return {}
    return {"xla_cpu_use_fusion_emitters": EMITTERS[layout.emitters]}


def scenario_mesh(devices: Sequence[jax.Device] | None = None) -> Mesh:
    """A 1-D mesh over ``devices`` (default: all local devices) along the scenario axis."""
    devices = jax.local_devices() if devices is None else devices
    return Mesh(np.asarray(devices), (SCENARIO_AXIS,))


def shard_scenarios(tree: Any, mesh: Mesh) -> Any:
    """Places a pytree with a leading scenario axis (divisible by the mesh size) on the mesh."""
    return jax.device_put(tree, NamedSharding(mesh, PartitionSpec(SCENARIO_AXIS)))


def process_share(n_items: int, process_id: int, num_processes: int) -> list[int]:
    """The items (e.g. sweep chunks) of one process: item ``i`` goes to ``i % num_processes``."""
    if isinstance(num_processes, bool) or int(num_processes) < 1:
        raise ValueError(f"num_processes must be >= 1, got {num_processes}")
    if not 0 <= int(process_id) < int(num_processes):
        raise ValueError(f"process_id must be in [0, {int(num_processes) - 1}], got {process_id}")
    return list(range(int(process_id), int(n_items), int(num_processes)))


def init_distributed(coordinator: str | None = None, num_processes: int | None = None, process_id: int | None = None, auto: bool = False) -> tuple[int, int]:
    """Starts ``jax.distributed`` (several hosts, one process each) and returns
    ``(process_id, num_processes)``.

    With ``coordinator`` (``host:port`` of process 0), ``num_processes`` and ``process_id``
    given, they are passed on; with ``auto`` the cluster is detected from the environment
    (SLURM, Open MPI, ``JAX_COORDINATOR_ADDRESS``/``JAX_NUM_PROCESSES``/``JAX_PROCESS_ID``;
    see ``jax.distributed.initialize``). Without either, nothing starts and ``(0, 1)`` is
    returned (or the given id/count: independent processes that share out work by index
    need no coordinator). Call before any JAX computation, after :func:`configure_cpu`.
    """
    if coordinator is None and not auto:
        n = 1 if num_processes is None else int(num_processes)
        i = 0 if process_id is None else int(process_id)
        process_share(0, i, n)  # validates
        return i, n
    if coordinator is not None and (num_processes is None or process_id is None):
        raise ValueError("a coordinator address needs num_processes and process_id too")
    kwargs = {}
    if coordinator is not None:
        process_share(0, process_id, num_processes)
        kwargs = dict(coordinator_address=coordinator, num_processes=int(num_processes), process_id=int(process_id))
    jax.distributed.initialize(**kwargs)
    return jax.process_index(), jax.process_count()


def cpu_name() -> str:
    """The host CPU's model name (``/proc/cpuinfo``; else what ``platform`` knows), for
    benchmark and experiment records."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"
