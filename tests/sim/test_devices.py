"""``jaxfdi.sim.devices``: importing jaxfdi changes no flag, ``configure_cpu`` sets them, the scan's
compiler options follow the layout, and ``simulate`` uses every core of a script by default."""

import jax
import numpy as np

import jaxfdi


def test_import_has_no_side_effects_and_configure_cpu_sets_the_flags():
    import json
    import os
    import subprocess
    import sys

    code = (
        "import os, sys, json; import jaxfdi, jaxfdi.viz, jaxfdi.tuning, jaxfdi.sweep\n"
        "before = dict(flags=os.environ.get('XLA_FLAGS'), pyplot='matplotlib.pyplot' in sys.modules)\n"
        "applied = jaxfdi.configure_cpu(2)\n"
        "import jax; n = len(jax.devices())\n"
        "print(json.dumps(dict(before=before, applied=applied, after=os.environ.get('XLA_FLAGS'), devices=n)))\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAXFDI_KEEP_XLA_FLAGS")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env | {"JAX_PLATFORMS": "cpu"}, timeout=120)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["before"] == {"flags": None, "pyplot": False}  # importing changes nothing
    assert r["applied"] and r["devices"] == 2
    assert "--xla_cpu_multi_thread_eigen=false" in r["after"] and "--xla_cpu_use_fusion_emitters=false" in r["after"]


def test_scan_options_come_from_the_layout(monkeypatch):
    from jaxfdi.fusion import LEAN, SIMULATOR
    from jaxfdi.sim.devices import scan_options

    cpu = jax.local_devices()[:1]
    monkeypatch.delenv("JAXFDI_KEEP_XLA_FLAGS", raising=False)
    assert scan_options(cpu, SIMULATOR) == {"xla_cpu_use_fusion_emitters": True}
    assert scan_options(cpu, LEAN) == {"xla_cpu_use_fusion_emitters": False}
    monkeypatch.setenv("JAXFDI_KEEP_XLA_FLAGS", "1")
    assert scan_options(cpu, LEAN) == {}


def test_simulate_uses_every_core_without_being_asked():
    import json
    import os
    import subprocess
    import sys

    code = (
        "import json, jaxfdi, jax, numpy as np\n"
        "m = jaxfdi.simulate(jaxfdi.sample_scenarios(6, seed=0), n_steps=1500)\n"
        "print(json.dumps(dict(devices=len(jax.devices()), signature=np.asarray(m.signature_peak).tolist(), alarm=np.asarray(m.alarm_time).tolist())))\n"
    )
    # the script runs as a user's does: default flags
    drop = ("XLA_FLAGS", "JAXFDI_KEEP_XLA_FLAGS", "JAXFDI_CPU")
    env = {k: v for k, v in os.environ.items() if k not in drop} | {"JAX_PLATFORMS": "cpu"}
    cores = len(os.sched_getaffinity(0))
    # float32 as a script runs it, here on one device
    here = jaxfdi.simulate(jaxfdi.sample_scenarios(6, seed=0), n_steps=1500)
    for extra, expected in (({}, cores), ({"JAXFDI_CPU": "keep"}, 1), ({"XLA_FLAGS": "--xla_force_host_platform_device_count=3"}, 3)):
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env | extra, timeout=120)
        assert out.returncode == 0, out.stderr
        got = json.loads(out.stdout.strip().splitlines()[-1])
        assert got["devices"] == expected, extra
        # other device counts: the same alarms, the same signature peaks to float32 rounding
        np.testing.assert_array_equal(got["alarm"], np.asarray(here.alarm_time))
        np.testing.assert_allclose(got["signature"], np.asarray(here.signature_peak), rtol=1e-4, atol=1e-5)
