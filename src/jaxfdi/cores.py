"""How many JAX devices the host CPU is split into, chosen before JAX starts.

The fast CPU set-up is one host device per core with single-threaded kernels (the work is
then split over the devices by the callers: ``simulate`` shards scenarios, ``nearest_reachable``
targets). ``configure_cpu()`` applies it and must run before JAX starts its backend (importing
jaxfdi changes nothing); ``use_all_cores()`` applies it on a library call's first use unless
someone already chose. Layer 1, so the kinematics and the simulator can both call it.
"""

from __future__ import annotations

import os
import warnings

import jax
import jaxlib


def ynn_fusion_crashes(version: str) -> bool:
    """True for the jaxlib releases whose CPU backend hands reductions and dots to YNNPACK
    fusions that kill the process on some x86-64 CPUs and not on others (jax-ml/jax#39257,
    "XLA:CPU __ynn_fusion crashes or hangs", reported for 0.10.2 and 0.11.0; openxla/xla#47374
    is another abort there). On the machine we checked, the simulator's scan, the exact
    kinematics and the tuning gradient contain no such fusion, but a broadcast-multiply-reduce
    or a dot (the identification's normal equations) gets one, and which ones do depends on
    the CPU."""
    try:
        release = tuple(int(p) for p in version.split(".")[:3])
    except ValueError:
        return False
    return (0, 10, 2) <= release < (0, 12, 0)


# Single-threaded CPU kernels make the small per-sample kernels of the scan faster
# (benchmarks/bench_simulate.py: cores are used through one device each instead); the classic
# fusion emitters compile faster and run the kinematics solver faster (docs/performance.md);
# where YNNPACK fusions crash, an empty list of them turns them off (older and newer jaxlibs
# may not know the flag, and XLA refuses unknown flags: it is set only where needed).
CPU_FLAGS = {"xla_cpu_multi_thread_eigen": "false", "xla_cpu_use_fusion_emitters": "false"} | (
    {"xla_cpu_experimental_ynn_fusion_type": ""} if ynn_fusion_crashes(jaxlib.__version__) else {}
)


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
    """Called by ``simulate``, ``tune``, ``run_sweep`` and the kinematics entry points
    (``nearest_reachable``, ``is_reachable`` and their chunked versions, on concrete inputs)
    before their first JAX work: applies ``configure_cpu()`` when JAX has not started yet and
    nobody chose a CPU layout, so a script that just calls them uses every core.
    ``JAXFDI_CPU=keep`` leaves XLA's default set-up (one device, threaded kernels). Once JAX
    has started nothing changes."""
    if os.environ.get("JAXFDI_CPU", "").lower() == "keep" or cpu_configured() or backends_started():
        return
    configure_cpu()
