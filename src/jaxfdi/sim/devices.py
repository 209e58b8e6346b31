"""Devices: how a batch is spread over them.

On CPU the fast set-up is one host device per core, single-threaded kernels, and the scenario
axis sharded over the devices; ``configure_cpu()`` sets it up and must run before JAX starts
its backend (importing jaxfdi changes nothing). On accelerators the same sharding spreads the
batch over all local devices; ``init_distributed`` joins several hosts.
"""

from __future__ import annotations

import os
import platform
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxfdi.fusion import EMITTERS, SIMULATOR, Layout

SCENARIO_AXIS = "scenario"


# Single-threaded CPU kernels make the small per-sample kernels of the scan faster
# (benchmarks/bench_simulate.py: cores are used through one device each instead); the classic
# fusion emitters compile faster and run the kinematics solver faster (docs/performance.md).
CPU_FLAGS = {"xla_cpu_multi_thread_eigen": "false", "xla_cpu_use_fusion_emitters": "false"}

# The simulator's scan is compiled with XLA's fusion emitters instead (``Layout.emitters``): on
# its lanes they run faster, as the classic ones let LLVM fall back to scalar code wherever a
# kernel updates a carry array in place (docs/performance.md). Compiler options of one program,
# CPU only.


def scan_options(devices: Sequence[jax.Device], layout: Layout = SIMULATOR) -> dict:
    """The compiler options of the simulator's program on CPU ``devices`` (none elsewhere):
    the emitters of ``layout`` (``jaxfdi.fusion.Layout``). ``JAXFDI_KEEP_XLA_FLAGS`` (read
    here, on every call: the options are part of the compiled program's cache key) leaves
    XLA's choice of emitters alone."""
    if os.environ.get("JAXFDI_KEEP_XLA_FLAGS") or not all(d.platform == "cpu" for d in devices):
        return {}
    return {"xla_cpu_use_fusion_emitters": EMITTERS[layout.emitters]}


def backends_started() -> bool:
    """True once JAX has started a backend (from then on XLA flags and device counts are fixed)."""
    try:
        from jax._src import xla_bridge  # noqa: PLC0415 (JAX has no public query; guarded)

        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):  # private API moved: assume started, stay safe
        return True


def configure_cpu(n_devices: int | None = None) -> bool:
    """Splits the host CPU into ``n_devices`` JAX devices (default: one per core) with
    single-threaded kernels (``CPU_FLAGS`` appended to ``XLA_FLAGS``, unless
    ``JAXFDI_KEEP_XLA_FLAGS`` is set). Call before any JAX computation.

    Returns True when the configuration was applied, False when JAX had already started
    (a warning says so and nothing changes). Does nothing to GPU or TPU backends.
    """
    if backends_started():
        warnings.warn("jaxfdi.configure_cpu() called after JAX started; CPU layout left unchanged", stacklevel=2)
        return False
    n = n_devices if n_devices is not None else (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)
    if int(n) < 1:
        raise ValueError(f"n_devices must be >= 1, got {n_devices}")
    flags = os.environ.get("XLA_FLAGS", "")
    if not os.environ.get("JAXFDI_KEEP_XLA_FLAGS"):
        flags += "".join(f" --{k}={v}" for k, v in CPU_FLAGS.items() if k not in flags)
        os.environ["XLA_FLAGS"] = flags.strip()
    if "xla_force_host_platform_device_count" not in flags:
        jax.config.update("jax_num_cpu_devices", int(n))
    return True


def cpu_configured() -> bool:
    """True when the CPU device count was chosen (by ``configure_cpu``, the user's
    ``jax_num_cpu_devices`` or XLA's host platform device count flag in ``XLA_FLAGS``)."""
    return jax.config.jax_num_cpu_devices != -1 or "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", "")


def use_all_cores() -> None:
    """Called by ``simulate``, ``tune`` and ``run_sweep`` before their first JAX work: applies
    ``configure_cpu()`` when JAX has not started yet and nobody chose a CPU layout, so a script
    that just calls ``jaxfdi.simulate`` uses every core. ``JAXFDI_CPU=keep`` leaves XLA's
    default set-up (one device, threaded kernels). Once JAX has started nothing changes."""
    if os.environ.get("JAXFDI_CPU", "").lower() == "keep" or cpu_configured() or backends_started():
        return
    configure_cpu()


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
