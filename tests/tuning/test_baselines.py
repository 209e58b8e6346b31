"""``jaxfdi.tuning.baselines``: the hard score and statistics on hand-made metrics, and the search
that skips candidates outside the speed bound."""

import numpy as np
import pytest

import jaxfdi
from jaxfdi import tuning
from tuning.cases import BATCH, N_STEPS, PARAMS


def test_hard_score_and_statistics_on_hand_made_metrics():
    nan, inf = np.nan, np.inf
    m = dict(
        faulty=np.array([True, True, True, True, False]),
        undetectable=np.array([False, False, True, False, False]),
        marginal=np.array([False, False, False, True, False]),
        excited=np.array([[1, 0, 0], [0, 1, 1], [0, 0, 0], [0, 0, 0], [0, 0, 0]], bool),  # runs 0, 1 detectable
        isolation_correct=np.array([True, False, False, True, False]),
        isolation_delay=np.array([0.05, nan, nan, 0.9, nan]),
        detected=np.array([True, True, False, True, False]),
        detection_delay=np.array([0.04, 0.03, nan, 0.9, nan]),
        false_alarm=np.array([False, False, False, False, False]),
        missed=np.array([False, False, False, False, False]),
    )
    ns = type("M", (), {})()
    vars(ns).update(m)
    # the second detectable run was not isolated: it costs the 3 s horizon; the undetectable
    # and the marginal runs (signature within the noise of h) are left out
    assert tuning.hard_score(ns, 3000, 1e-3) == pytest.approx((50.0 + 3000.0) / 2)
    free = type("M", (), {})()
    vars(free).update(false_alarm=np.array([False, True, False, False, False]))
    s = tuning.hard_statistics(ns, free)
    assert s["isolation_delay_mean_ms"] == pytest.approx(50.0) and s["detection_delay_mean_ms"] == pytest.approx(35.0)
    assert s["false_alarm_rate"] == 0.2 and s["false_alarms_fault_free"] == 1 and s["isolation_accuracy"] == 0.5
    assert s["undetectable"] == 1 and s["marginal"] == 1
    vars(ns)["false_alarm"] = np.array([False, False, False, False, True])
    assert tuning.hard_score(ns, 3000, 1e-3) == inf


def test_loop_radii_and_search_respect_the_bound():
    k_r = np.array([[20.0, 20.0, 20.0], [100.0, 300.0, 2000.0]])
    k_i = np.array([[200.0, 100.0, 420.0], [600.0, 3000.0, 20000.0]])
    for kr, ki, rho in zip(k_r, k_i, tuning.loop_radii(PARAMS, k_r, k_i)):
        np.testing.assert_allclose(rho, jaxfdi.spectral_radius(tuning.with_gains(PARAMS, kr, ki, 0.6).observer, PARAMS.dt), rtol=1e-10)
    # the default gains break the faster-than-plant bound on joint 1: skipped, nothing simulated
    out = tuning.search([(20.0, 200.0, 0.6)], PARAMS, BATCH, n_steps=N_STEPS)
    assert out["evaluated"] == 0 and out["skipped"] == 1 and out["params"] is None
    cands = tuning.grid_candidates(4)
    assert len(cands) == 64 and 0 < tuning.n_feasible(cands, PARAMS) < 64
