"""``jaxfdi.sensitivity.inverse``: the least-squares estimate recovers fault parameters that a
linear model put into hand-made residuals (float64), and ``with_faults`` adds them to a scenario."""

import numpy as np
import pytest

from jaxfdi import sensitivity as S
from sensitivity.cases import synthetic


def linear_case(batch=()):
    rng = np.random.default_rng(0)
    res = rng.normal(size=batch + (60, 5, 8))  # every fault seen by the residuals, full rank
    scale = np.array([0.1, 0.2, 0.1, 1e-3, 2e-3])  # V for x_c1, m for r_g
    nominal = rng.normal(size=batch + (60, 5))
    return synthetic(res * scale[:, None], scale=scale, nominal=nominal)


def test_the_estimate_is_the_least_squares_solution():
    sens = linear_case()
    p = np.array([1e-3, 0.0, 2e-3, 1e-4, 0.0, -1e-4, 5e-4, 0.0])
    observed = np.asarray(sens.nominal_residuals) + np.einsum("nrf,f->nr", np.asarray(sens.residuals), p)
    est = S.inverse_sensitivity(sens, observed)
    np.testing.assert_allclose(est.estimate, p, rtol=0, atol=1e-13)  # O(1) nominal residuals: deviations to their rounding
    assert est.fault_names == S.fault_names(3) and est.rank == 8 and est.residual_rms < 1e-10 and est.deviation_rms > 0
    # noise on top: the numpy least squares of the threshold-scaled block
    noisy = observed + np.random.default_rng(1).normal(0, 1e-4, observed.shape)
    a = (np.asarray(sens.residuals) / np.asarray(sens.residual_scale)[None, :, None]).reshape(-1, 8)
    y = ((noisy - np.asarray(sens.nominal_residuals)) / np.asarray(sens.residual_scale)).reshape(-1)
    np.testing.assert_allclose(S.inverse_sensitivity(sens, noisy).estimate, np.linalg.lstsq(a, y, rcond=None)[0], rtol=1e-10, atol=1e-14)
    # the nominal run itself: nothing to explain
    assert np.abs(S.inverse_sensitivity(sens, sens.nominal_residuals).estimate).max() == 0.0


def test_a_batch_and_a_window():
    sens = linear_case(batch=(2,))
    p = np.array([[1e-3] * 8, [0.0] * 7 + [2e-3]])
    observed = np.asarray(sens.nominal_residuals) + np.einsum("bnrf,bf->bnr", np.asarray(sens.residuals), p)
    est = S.inverse_sensitivity(sens, observed, window=(0.01, 0.05))
    assert est.estimate.shape == (2, 8) and est.residual_rms.shape == (2,)
    np.testing.assert_allclose(est.estimate, p, rtol=0, atol=1e-13)  # O(1) nominal residuals: deviations to their rounding


def test_bad_observations_are_refused():
    sens = linear_case()
    bad = np.array(sens.nominal_residuals)
    with pytest.raises(ValueError, match=r"observed must have shape \(60, 5\)"):
        S.inverse_sensitivity(sens, bad[:10])
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="observed must be finite"):
        S.inverse_sensitivity(sens, bad)


def test_with_faults_adds_the_parameters_to_the_scenario():
    base = S.nominal_scenario()
    sc = S.with_faults(base, {"A2": 0.25, "E3": 1e-3, "Gy": -2e-3})
    np.testing.assert_array_equal(np.asarray(sc.fault), [0.0, 0.25, 0.0])
    np.testing.assert_array_equal(np.asarray(sc.sensor.bias), [0.0, 0.0, 1e-3])
    np.testing.assert_array_equal(np.asarray(sc.sensor.gripper_bias), [0.0, -2e-3])
    np.testing.assert_array_equal(np.asarray(sc.theta_goal), np.asarray(base.theta_goal))
    with pytest.raises(ValueError, match="faults: unknown fault 'A7'"):
        S.with_faults(base, {"A7": 0.1})
    with pytest.raises(ValueError, match=r"fault \(actuator level k\)"):
        S.with_faults(base, {"A1": 1.5})
