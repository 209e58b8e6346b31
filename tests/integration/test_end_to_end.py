"""Features together, as a user combines them: shipped parameter sets (the defaults and the
gradient-tuned set of the gain-tuning experiment) with the supervisor on fresh scenarios, and
gains tuned on the coupled plant then swept."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxfdi
from jaxfdi import io, tuning


def test_tuned_on_the_rigid_plant_then_swept_over_payload_and_gravity(tmp_path):
    # the features together: tune the gains on the coupled plant, save them, sweep the
    # coupled plant with them over payload and gravity, and check the sweep against simulate
    result = jaxfdi.tune(iterations=2, batch_size=16, n_steps=300, calibration_runs=0, recalibrate_every=0, plant="rigid", dtype=jnp.float64)
    assert len(result.history) == 2 and np.all(np.isfinite([h["objective"] for h in result.history]))
    moved = np.asarray(result.params.observer.k_r) != np.asarray(jaxfdi.default_params().observer.k_r)
    assert np.any(moved)  # the gradient through the coupled plant moved the gains
    params_file = jaxfdi.io.save_params(tmp_path / "rigid_tuned.json", result.params)
    spec = jaxfdi.sweep.load_sweep(
        dict(
            sweep=dict(name="rigid", plant="rigid", samples=4, steps=300, dtype="float64", params_file=str(params_file)),
            scenario=dict(payload=[0.0, 2.0], gravity=[0.0, 9.81]),
        )
    )
    jaxfdi.run_sweep(spec, tmp_path / "out")
    res = jaxfdi.sweep.load_results(spec, tmp_path / "out")
    assert sorted(set(res["payload"])) == [0.0, 2.0] and sorted(set(res["gravity"])) == [0.0, 9.81]
    scen, params, _ = jaxfdi.sweep.chunk_scenarios(spec, 0)
    assert isinstance(scen.plant, jaxfdi.dynamics.RigidArm)
    heavy = np.asarray(scen.plant.masses)[:, -1] > 2.0
    np.testing.assert_array_equal(heavy, np.asarray(res["payload"]) == 2.0)
    direct = jaxfdi.simulate(scen, params=params, n_steps=300, dtype=jnp.float64)
    np.testing.assert_array_equal(np.asarray(direct.final_theta)[:, 0], res["final_theta_1"])


TUNED = Path(__file__).resolve().parents[2] / "experiments" / "results" / "gain_tuning" / "tuned_params.json"
FRESH_SEED = 90210  # used by no other test, tuning run or experiment


@pytest.mark.parametrize("which", ["defaults", "tuned"])
def test_shipped_gains_with_the_supervisor(which):
    params = jaxfdi.default_params() if which == "defaults" else io.load_params(TUNED)
    # the paper's rules: the FDI loop is stable and faster than the plant's PI loop
    rho = np.asarray(jaxfdi.spectral_radius(params.observer, params.dt))
    assert np.all(rho < tuning.default_radius(params))
    faulty = jaxfdi.sample_scenarios(448, seed=FRESH_SEED, faults=jaxfdi.all_fault_matrices(3)[1:], encoder_noise=2e-4)
    free = tuning.fault_free_runs(256, seed=FRESH_SEED + 1, encoder_noise=2e-4)
    m = jax.device_get(jaxfdi.simulate(faulty, params=params, supervisor=True))
    m0 = jax.device_get(jaxfdi.simulate(free, params=params, supervisor=True))
    fa = np.asarray(m.false_alarm)
    assert fa.sum() <= len(fa) / 200  # at most 1 false alarm in 200 faulty runs, re-plans included
    assert not np.any(np.asarray(m0.false_alarm)) and not np.any(np.asarray(m0.replanned))
    iso = np.asarray(m.isolation_correct)
    assert iso.mean() >= 0.99
    assert np.mean(np.asarray(m.excess_error)[iso] <= 1e-3) >= 0.99  # within 1 mm of the optimum
    assert np.mean(np.asarray(m.alarm_correct)[iso]) >= 0.99
    rec = np.asarray(m.recovery_time)[iso & np.asarray(m.replanned)]
    assert rec.size > 0.9 * iso.sum() and 0.1 < np.mean(rec) < 1.0  # the recovery time is reported
