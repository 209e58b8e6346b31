"""``jaxfdi.cores``: the CPU split into one device per core, applied by ``use_all_cores`` only
before JAX starts and only when nobody chose a layout; re-exported unchanged by ``jaxfdi.sim.devices``."""

import json
import os
import subprocess
import sys
import warnings

import pytest

import jaxfdi
from jaxfdi import cores
from jaxfdi.sim import devices


def test_the_old_names_are_the_same_objects():
    for name in ("CPU_FLAGS", "backends_started", "configure_cpu", "cpu_configured", "use_all_cores"):
        assert getattr(devices, name) is getattr(cores, name), name
    assert jaxfdi.configure_cpu is cores.configure_cpu
    assert jaxfdi.sim.CPU_FLAGS is cores.CPU_FLAGS and jaxfdi.sim.backends_started is cores.backends_started


def test_after_jax_started_nothing_changes(monkeypatch):
    import jax

    jax.devices()  # started (the suite's conftest chose one device)
    assert cores.backends_started() and cores.cpu_configured()
    flags = os.environ.get("XLA_FLAGS")
    monkeypatch.delenv("JAXFDI_CPU", raising=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cores.use_all_cores()  # silent: someone chose
    assert os.environ.get("XLA_FLAGS") == flags
    with pytest.warns(UserWarning, match="after JAX started"):
        assert cores.configure_cpu() is False


def test_use_all_cores_in_a_fresh_interpreter():
    code = (
        "import json, os; from jaxfdi import cores\n"
        "cores.use_all_cores()\n"
        "import jax\n"
        "print(json.dumps(dict(devices=len(jax.devices()), flags=os.environ.get('XLA_FLAGS', ''))))\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAXFDI_KEEP_XLA_FLAGS", "JAXFDI_CPU")} | {"JAX_PLATFORMS": "cpu"}
    n_cores = len(os.sched_getaffinity(0))
    for extra, devices_, flagged in (({}, n_cores, True), ({"JAXFDI_CPU": "keep"}, 1, False)):
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env | extra, timeout=120)
        assert out.returncode == 0, out.stderr
        got = json.loads(out.stdout.strip().splitlines()[-1])
        assert got["devices"] == devices_, extra
        assert ("--xla_cpu_multi_thread_eigen=false" in got["flags"]) == flagged, extra
