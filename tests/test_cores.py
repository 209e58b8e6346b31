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


def test_ynn_fusions_are_off_where_they_crash():
    # jax-ml/jax#39257: jaxlib 0.10.2 and 0.11.0 kill the process in YNNPACK fusions on some
    # x86-64 CPUs; there the CPU set-up turns them off, elsewhere it leaves XLA's flag alone
    # (a jaxlib that does not know a flag refuses to start)
    import jax
    import jax.numpy as jnp
    import jaxlib

    assert cores.ynn_fusion_crashes("0.10.2") and cores.ynn_fusion_crashes("0.11.0") and cores.ynn_fusion_crashes("0.11.3.dev1")
    assert not cores.ynn_fusion_crashes("0.10.1") and not cores.ynn_fusion_crashes("0.12.0") and not cores.ynn_fusion_crashes("0.4.30")
    assert not cores.ynn_fusion_crashes("nightly")
    crashes = cores.ynn_fusion_crashes(jaxlib.__version__)
    assert ("xla_cpu_experimental_ynn_fusion_type" in cores.CPU_FLAGS) == crashes
    if crashes:  # the suite runs under configure_cpu: a broadcast-multiply-reduce gets no YNNPACK fusion
        assert "--xla_cpu_experimental_ynn_fusion_type=" in os.environ["XLA_FLAGS"]
        text = jax.jit(lambda x: jnp.sum(x[..., None] * x[None], axis=1)).lower(jnp.ones((64, 64))).compile().as_text()
        assert "__ynn_fusion" not in text
