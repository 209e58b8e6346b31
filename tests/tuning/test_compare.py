"""``jaxfdi.tuning.compare``: the delay / false-alarm curve replays the alarm rule on the recorded
statistic: at the given thresholds it is the simulator's hard detector."""

import numpy as np
import pytest

import jaxfdi


def test_delay_curve_at_the_given_thresholds_is_the_hard_detector():
    # the curve replays the alarm rule on the recorded statistic: at factor 1 it must give the
    # simulator's own isolation and false alarms on the same runs
    from jaxfdi.tuning.compare import CompareConfig, batches, delay_curve, fault_free_peaks

    # as many fault-free runs as faulty ones: the two plain runs below share one program
    config = CompareConfig(n_faulty=21, n_fault_free=21, n_sensor=0, n_roc=21, n_steps=1500)
    arm = jaxfdi.Arm()
    data = batches(config, arm)
    for name in ("observer", "imm"):
        params = jaxfdi.default_params(generator=name, threshold=0.5 * np.asarray(jaxfdi.residuals.generator_class(name).threshold))
        curve = delay_curve(params, data["faulty"], fault_free_peaks(params, data["fault_free"], config, arm), config, arm, factors=(1.0,))
        m = jaxfdi.simulate(data["faulty"], params=params, n_steps=config.n_steps)
        free = jaxfdi.simulate(data["fault_free"], params=params, n_steps=config.n_steps)
        keep = np.asarray(m.excited).any(-1)
        assert curve["isolated"][0] == pytest.approx(np.mean(np.asarray(m.isolation_correct)[keep]))
        assert curve["false_alarm_rate"][0] == pytest.approx(np.mean(np.asarray(free.false_alarm)))
        iso = np.where(
            np.asarray(m.isolation_correct), np.asarray(m.isolation_delay), (config.n_steps - np.ceil(np.asarray(data["faulty"].onset) / 1e-3)) * 1e-3
        )
        assert curve["delay_ms"][0] == pytest.approx(1e3 * np.mean(iso[keep]), rel=1e-5)
