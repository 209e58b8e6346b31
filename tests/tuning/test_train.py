"""``jaxfdi.tuning.train``: ``TuneConfig`` checks every field before anything runs; ``tune``
reports progress, its schedules follow optax, it refuses bad input and moves only the
trainable parameters."""

import re

import numpy as np
import pytest

import jaxfdi
from jaxfdi import tuning
from tuning.cases import PARAMS


def test_tune_config_checks_every_field_before_anything_runs():
    c = tuning.TuneConfig(batch_size=64)
    assert c.n_fault_free == 16 and c.trainable is None and tuning.trainable_for(jaxfdi.default_params()) == tuning.TRAINABLE
    for bad, match in [
        (dict(iterations=0), "iterations must be a positive integer"),
        (dict(budget=-1.0), "budget"),
        (dict(temperature_end=0.0), "temperature_end"),
        (dict(fault_free_fraction=1.0), "fault_free_fraction = 1 is outside its allowed range"),
        (dict(mismatch=1.5), "mismatch = 1.5"),
        (dict(trainable=("k_r", "hold")), "trainable must be a non-empty subset"),
        (dict(batch_size=2), "batch_size must be at least 3"),
        (dict(seed=-1), "seed must be an integer in [0, 2**32)"),
        (dict(seed=1.5), "seed must be an integer in [0, 2**32)"),
    ]:
        with pytest.raises(ValueError, match=re.escape(match)):
            tuning.TuneConfig(**bad)
    with pytest.raises(ValueError, match="calibration_runs must be 0 or at least"):
        tuning.TuneConfig(calibration_runs=10).check_for(3)


def test_tune_reports_progress_and_schedules_follow_optax():
    calls = []
    res = jaxfdi.tune(
        iterations=3,
        batch_size=8,
        n_steps=120,
        calibration_runs=0,
        recalibrate_every=0,
        trainable=("k_r",),
        progress=lambda d, t, i: calls.append((d, t, sorted(i))),
    )
    assert [c[:2] for c in calls] == [(1, 3), (2, 3), (3, 3)] and calls[0][2] == ["T", "delay", "h", "obj"]
    lr = [r["learning_rate"] for r in res.history]
    temp = [r["temperature"] for r in res.history]
    np.testing.assert_allclose(lr, [0.05, 0.05 * 0.55, 0.005], rtol=1e-6)  # cosine to a tenth
    np.testing.assert_allclose(temp, [0.1, np.sqrt(0.1 * 0.01), 0.01], rtol=1e-6)  # geometric


def test_tune_api_rejects_bad_input():
    with pytest.raises(ValueError, match="budget"):
        tuning.tune(budget=-1.0)
    with pytest.raises(ValueError, match="unstable"):
        tuning.tune(tuning.with_gains(PARAMS, 20.0, 500.0, 0.6))  # K_I > K_R / tau on joint 1
    with pytest.raises(ValueError, match="temperature"):
        tuning.tune(temperature=(0.1, 0.0))
    with pytest.raises(ValueError, match="false_alarm_rate"):
        tuning.tune(false_alarm_rate=0.0)
    with pytest.raises(ValueError, match="batch_size must be at least 3"):
        tuning.tune(batch_size=2)
    with pytest.raises(ValueError, match="trainable"):
        tuning.tune(trainable=("k_r", "hold"))


def test_tune_moves_only_the_trainable_parameters():
    start = tuning.with_gains(PARAMS, (60.0, 60.0, 60.0), (600.0, 600.0, 600.0), 0.6, (0.0, 0.1, 0.2))
    res = tuning.tune(start, trainable=("k_r",), iterations=3, batch_size=8, n_steps=200, calibration_runs=0, learning_rate=0.2)
    p = res.params
    assert not np.allclose(p.observer.k_r, 60.0)
    np.testing.assert_array_equal(p.observer.k_i, start.observer.k_i)
    np.testing.assert_array_equal(p.detector.effort_gain, start.detector.effort_gain)  # 0 stays 0 (not the logit floor)
    assert all(r["effort_gain"] == [0.0, 0.1, 0.2] for r in res.history)
