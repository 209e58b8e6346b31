"""``jaxfdi.tuning.calibrate``: thresholds calibrated on fault-free runs bound the hard detector's
false-alarm rate, on those runs and on others."""

import jax
import numpy as np
import pytest

import jaxfdi
from jaxfdi import tuning
from tuning.cases import N_STEPS, PARAMS


def test_calibrated_thresholds_bound_the_hard_false_alarm_rate():
    p = tuning.with_gains(PARAMS, 60.0, 600.0, 0.6)
    kw = dict(n_steps=N_STEPS, mismatch=0.05, encoder_noise=2e-4)
    cal = tuning.calibrate_thresholds(p, false_alarm_rate=0.05, n_runs=3000, seed=11, **kw)
    h = cal["threshold"]
    assert np.all(cal["exceed"] <= tuning.per_joint_rate(0.05, 3) * 3000) and np.all(cal["exceed"] >= 1)
    q = tuning.with_gains(p, p.observer.k_r, p.observer.k_i, h)
    fault_free = lambda seed, n: tuning.fault_free_runs(n, seed=seed, mismatch=0.05, encoder_noise=2e-4)  # noqa: E731
    # the hard detector on the calibration runs themselves: exactly the runs over h
    m = jax.device_get(jaxfdi.simulate(fault_free(11, 3000), params=q, n_steps=N_STEPS))
    assert float(np.mean(m.false_alarm)) == pytest.approx(cal["false_alarm_rate_calibration"], abs=1.5 / 3000)
    # and on other runs the rate is the target: 200 expected in 4000, 4 sigma = 55
    m = jax.device_get(jaxfdi.simulate(fault_free(12, 4000), params=q, n_steps=N_STEPS))
    assert abs(int(np.sum(m.false_alarm)) - 200) < 55
    with pytest.raises(ValueError, match="n_runs must be at least"):
        tuning.calibrate_thresholds(p, false_alarm_rate=1e-4, n_runs=1000, **kw)
