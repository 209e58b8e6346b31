"""The IMM residual generator (``jaxfdi.residuals.imm``) against filterpy's ``IMMEstimator``; a
blocked joint is found; the settings' checks."""

import dataclasses

import jax
import numpy as np
import pytest
from filterpy.kalman import IMMEstimator, KalmanFilter

from jaxfdi.core.plant import split
from jaxfdi.residuals import check_imm
from residuals.cases import BLOCK_AT, MODEL, Q_OMEGA, Q_THETA, J, R, imm_settings, run_imm, simulate


def filterpy_imm(settings, theta0, u, y):
    """filterpy's IMMEstimator per joint (healthy and blocked KalmanFilter), same F, B, H, Q, R."""
    n = len(y)
    mu, xs, ps = np.empty((n, J, 2)), np.empty((n, J, 2)), np.empty((n, J, 2, 2))
    p_sw = float(settings.p_switch)
    for j in range(J):
        filters = []
        for f, b, q in (
            (MODEL.a[j], MODEL.b[j][:, None], np.diag([Q_THETA[j], Q_OMEGA[j]])),
            (np.diag([1.0, 0.0]), np.zeros((2, 1)), np.diag([settings.q_theta_blocked[j], settings.q_omega_blocked[j]])),
        ):
            kf = KalmanFilter(dim_x=2, dim_z=1, dim_u=1)
            kf.F, kf.B, kf.Q = f, b, q
            kf.H, kf.R = np.array([[1.0, 0.0]]), np.array([[R[j]]])
            kf.x, kf.P = np.array([[theta0[j]], [0.0]]), np.diag([R[j], Q_OMEGA[j]])
            filters.append(kf)
        imm = IMMEstimator(filters, np.array([1 - p_sw, p_sw]), np.array([[1 - p_sw, p_sw], [p_sw, 1 - p_sw]]))
        for i in range(n):
            imm.predict(np.array([[u[i, j]]]))
            imm.update(np.array([[y[i, j]]]))
            mu[i, j], xs[i, j], ps[i, j] = imm.mu, imm.x[:, 0], imm.P
    return mu, xs, ps


def test_imm_matches_filterpy_and_sees_a_block():
    theta0, u, y = simulate(2000, seed=2, block_joint=1, block_at=BLOCK_AT)
    settings = imm_settings()
    est, p_blocked, log_odds = jax.jit(run_imm)(settings, split(MODEL), theta0, u, y)
    np.testing.assert_allclose(jax.nn.sigmoid(log_odds), p_blocked, rtol=1e-12, atol=1e-300)
    mu, xs, ps = filterpy_imm(settings, theta0, u, y)
    np.testing.assert_allclose(p_blocked, mu[..., 1], rtol=0, atol=1e-8)
    np.testing.assert_allclose(est.theta, xs[..., 0], rtol=0, atol=1e-8)
    np.testing.assert_allclose(est.omega, xs[..., 1], rtol=0, atol=1e-8)
    for got, (k, m) in ((est.p00, (0, 0)), (est.p01, (0, 1)), (est.p11, (1, 1))):
        np.testing.assert_allclose(got, ps[..., k, m], rtol=1e-8, atol=1e-8 * np.abs(ps[..., k, m]).max())
    p_blocked = np.asarray(p_blocked)
    # the blocked joint is found within a few tens of ms (1 ms samples); the others stay healthy
    # (y[i] is measured after the step from sample i: y[BLOCK_AT] is the first blocked sample)
    assert p_blocked[:BLOCK_AT, 1].max() < 0.5
    delay = int(np.argmax(p_blocked[BLOCK_AT:, 1] > 0.9))
    assert p_blocked[BLOCK_AT + delay, 1] > 0.9 and delay < 40, delay
    assert p_blocked[BLOCK_AT + 100 :, 1].mean() > 0.98 and np.mean(p_blocked[BLOCK_AT + 100 :, 1] < 0.9) < 0.01
    assert p_blocked[:, [0, 2]].max() < 0.9 and p_blocked[:, [0, 2]].mean() < 0.05


@pytest.mark.parametrize(
    "change, message",
    [
        ({"p_switch": 0.0}, r"ImmSettings.p_switch = 0 is outside its allowed range \(0, 1\) per sample"),
        ({"p_switch": 1.0}, r"ImmSettings.p_switch = 1 is outside"),
        ({"q_omega_blocked": np.zeros(3)}, r"ImmSettings.q_omega_blocked = 0 is outside its allowed range \(0, inf\)"),
        ({"r": -np.ones(3)}, r"ImmSettings.r = -1 is outside"),
    ],
)
def test_imm_settings_are_checked(change, message):
    check_imm(imm_settings())
    with pytest.raises(ValueError, match=message):
        check_imm(dataclasses.replace(imm_settings(), **change))
