"""The numba peer of the benchmark (benchmarks/numba_loop.py) simulates the same model as
jaxfdi.simulate: float64, same outcomes on a small batch with faults that raise alarms."""

import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from reference_numpy import simulate_numpy

import jaxfdi

pytest.importorskip("numba")
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from numba_loop import bench_numba, numba_inputs, simulate_numba  # noqa: E402

N_STEPS = 2000
STREAMED = ("theta0_hat", "k_hat", "peak_healthy_stat", "signature_peak", "noise_peak", "joint_motion")


def close_with_nans(a, b, tol):
    a, b = np.asarray(a), np.asarray(b)
    assert np.array_equal(np.isfinite(a), np.isfinite(b)) and np.array_equal(np.isnan(a), np.isnan(b))
    both = np.isfinite(a)
    np.testing.assert_allclose(a[both], b[both], rtol=0, atol=tol)


@pytest.fixture(scope="module")
def quiet():
    scen = jaxfdi.sample_scenarios(64, seed=3, encoder_noise=0.0)
    s, p = numba_inputs(scen)
    return scen, simulate_numba(s, p, N_STEPS, np.float64)


def test_matches_jaxfdi_without_noise(quiet):
    scen, r = quiet
    m = jaxfdi.simulate(scen, n_steps=N_STEPS, dtype=jnp.float64)
    np.testing.assert_allclose(r["final_theta"], np.asarray(m.final_theta), rtol=0, atol=1e-9)
    assert np.array_equal(r["alarm_time"], np.asarray(m.alarm_time))  # alarm steps exactly (inf: none)
    fired = r["alarm_step"] < N_STEPS
    faulty = (scen.fault > 0) & (r["onset_step"] < N_STEPS)[:, None]
    assert (fired & faulty).sum() >= 20 and faulty.sum() >= 40  # the batch exercises detection
    for name in STREAMED:
        close_with_nans(r[name], getattr(m, name), 1e-9)
    close_with_nans(np.where(faulty, r["theta_block"], np.nan), m.theta0_true, 1e-12)


def test_matches_numpy_reference_with_noise():
    scen = jaxfdi.sample_scenarios(64, seed=4)  # encoder noise on (2e-4 rad)
    s, p = numba_inputs(scen)
    r = simulate_numba(s, p, N_STEPS, np.float64)
    args = (p["dt"], p["kp"], p["ki"], p["u_max"], p["k_r"], p["k_i"], p["model_a"], p["model_b"], p["threshold"], p["hold"], N_STEPS)
    ref = simulate_numpy(s, None, *args, record=False, effort_gain=p["effort_gain"], effort_pole=p["effort_pole"], drive_level=p["drive_level"])
    np.testing.assert_allclose(r["final_theta"], ref["final_theta"], rtol=0, atol=1e-9)
    assert np.array_equal(r["alarm_step"], ref["alarm_step"]) and np.array_equal(r["onset_step"], ref["onset_step"][:, 0])
    assert (r["alarm_step"] < N_STEPS).sum() >= 20
    for name in STREAMED:
        close_with_nans(r[name], ref[name], 1e-9)


def test_bench_numba_reports_one_thread():
    out = bench_numba(16, 50, threads=1, repeats=1)
    assert out["threads"] == 1 and out["seconds"] > 0 and out["steps_per_s"] == pytest.approx(16 * 50 / out["seconds"])
