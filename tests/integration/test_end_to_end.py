"""Features together, as a user combines them: shipped parameter sets (the defaults and the
gradient-tuned set of the gain-tuning experiment) with the supervisor on fresh scenarios."""

from pathlib import Path

import jax
import numpy as np
import pytest

import jaxfdi
from jaxfdi import io, tuning

TUNED = Path(__file__).resolve().parents[1] / "experiments" / "results" / "gain_tuning" / "tuned_params.json"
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
