"""The numba peer of the benchmark (benchmarks/numba_loop.py) simulates the same model as
jaxfdi.simulate: float64, same outcomes on a small batch with faults that raise alarms.

numba runs in a child process of its own: it brings a second LLVM (llvmlite's) into the
process, and the suite's workers that had it loaded beside XLA's were the ones that crashed
inside XLA's compiler (two LLVMs in one process are a known source of such crashes,
numba/numba#7857). The child returns its inputs and results in an ``.npz``."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from reference_numpy import simulate_numpy

import jaxfdi

if importlib.util.find_spec("numba") is None:  # not importorskip: that would load numba here
    pytest.skip("numba is not installed", allow_module_level=True)

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"
N_STEPS = 2000
STREAMED = ("theta0_hat", "k_hat", "peak_healthy_stat", "signature_peak", "noise_peak", "joint_motion")

CHILD = """
import json, sys
import numpy as np
sys.path.insert(0, sys.argv[1])
import jaxfdi
from numba_loop import bench_numba, numba_inputs, simulate_numba
out = sys.argv[2]
runs = {}
for name, seed, quiet in (("quiet", 3, True), ("noisy", 4, False)):
    s, p = numba_inputs(jaxfdi.sample_scenarios(64, seed=seed, **(dict(encoder_noise=0.0) if quiet else {})))
    r = simulate_numba(s, p, int(sys.argv[3]), np.float64)
    runs.update({f"{name}.r.{k}": v for k, v in r.items()}, **{f"{name}.s.{k}": v for k, v in s.items()}, **{f"{name}.p.{k}": np.asarray(v) for k, v in p.items()})
np.savez(out + ".npz", **runs)
with open(out + ".json", "w") as fh:
    json.dump(bench_numba(16, 50, threads=1, repeats=1), fh)
"""


@pytest.fixture(scope="module")
def numba_runs(tmp_path_factory):
    """``({run: {"r": results, "s": inputs, "p": params}}, bench_numba's dict)`` from the child."""
    out = tmp_path_factory.mktemp("numba") / "runs"
    proc = subprocess.run([sys.executable, "-c", CHILD, str(BENCHMARKS), str(out), str(N_STEPS)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    runs: dict = {}
    with np.load(str(out) + ".npz") as z:
        for key in z.files:
            run, part, name = key.split(".", 2)
            value = z[key]
            runs.setdefault(run, {}).setdefault(part, {})[name] = value.item() if part == "p" and value.ndim == 0 else value
    return runs, json.loads(Path(str(out) + ".json").read_text())


def close_with_nans(a, b, tol):
    a, b = np.asarray(a), np.asarray(b)
    assert np.array_equal(np.isfinite(a), np.isfinite(b)) and np.array_equal(np.isnan(a), np.isnan(b))
    both = np.isfinite(a)
    np.testing.assert_allclose(a[both], b[both], rtol=0, atol=tol)


def test_matches_jaxfdi_without_noise(numba_runs):
    scen = jaxfdi.sample_scenarios(64, seed=3, encoder_noise=0.0)
    r = numba_runs[0]["quiet"]["r"]
    m = jaxfdi.simulate(scen, n_steps=N_STEPS, dtype=jnp.float64)
    np.testing.assert_allclose(r["final_theta"], np.asarray(m.final_theta), rtol=0, atol=1e-9)
    assert np.array_equal(r["alarm_time"], np.asarray(m.alarm_time))  # alarm steps exactly (inf: none)
    fired = r["alarm_step"] < N_STEPS
    faulty = (scen.fault > 0) & (r["onset_step"] < N_STEPS)[:, None]
    assert (fired & faulty).sum() >= 20 and faulty.sum() >= 40  # the batch exercises detection
    for name in STREAMED:
        close_with_nans(r[name], getattr(m, name), 1e-9)
    close_with_nans(np.where(faulty, r["theta_block"], np.nan), m.theta0_true, 1e-12)


def test_matches_numpy_reference_with_noise(numba_runs):
    run = numba_runs[0]["noisy"]  # encoder noise on (2e-4 rad)
    r, s, p = run["r"], run["s"], run["p"]
    args = (p["dt"], p["kp"], p["ki"], p["u_max"], p["k_r"], p["k_i"], p["model_a"], p["model_b"], p["threshold"], p["hold"], N_STEPS)
    ref = simulate_numpy(s, None, *args, record=False, effort_gain=p["effort_gain"], effort_pole=p["effort_pole"], drive_level=p["drive_level"])
    np.testing.assert_allclose(r["final_theta"], ref["final_theta"], rtol=0, atol=1e-9)
    assert np.array_equal(r["alarm_step"], ref["alarm_step"]) and np.array_equal(r["onset_step"], ref["onset_step"][:, 0])
    assert (r["alarm_step"] < N_STEPS).sum() >= 20
    for name in STREAMED:
        close_with_nans(r[name], ref[name], 1e-9)


def test_bench_numba_reports_one_thread(numba_runs):
    out = numba_runs[1]
    assert out["threads"] == 1 and out["seconds"] > 0 and out["steps_per_s"] == pytest.approx(16 * 50 / out["seconds"])


def test_numba_stays_out_of_this_process(numba_runs):
    assert "numba" not in sys.modules and "llvmlite" not in sys.modules
