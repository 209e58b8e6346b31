"""The Kalman residual generators (jaxfdi.residuals.kalman) against independent references:
a textbook Kalman filter in numpy matrix form, and filterpy's IMMEstimator; gradients
against central differences; float32 under jit and vmap; the settings' checks."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from filterpy.kalman import IMMEstimator, KalmanFilter

from jaxfdi.core.plant import DEFAULT_DT, DEFAULT_GAIN, DEFAULT_TAU, servo_zoh, split
from jaxfdi.residuals import (
    ImmSettings,
    KalmanSettings,
    check_imm,
    check_kalman,
    imm_estimate,
    imm_init,
    imm_update,
    kalman_init,
    kalman_update,
)

MODEL = servo_zoh(DEFAULT_TAU, DEFAULT_GAIN, DEFAULT_DT)
J = len(DEFAULT_TAU)
Q_THETA = np.array([1e-10, 2e-10, 1e-10])
Q_OMEGA = np.array([1e-6, 2e-6, 5e-7])
R = np.array([4e-8, 1e-8, 9e-8])
BLOCK_AT = 1000  # sample of the block in the IMM run (1 s)


def kalman_settings(forget=0.98):
    return KalmanSettings(jnp.asarray(Q_THETA), jnp.asarray(Q_OMEGA), jnp.asarray(R), jnp.asarray(forget))


def imm_settings(p_switch=1e-3):
    return ImmSettings(jnp.asarray(Q_THETA), jnp.asarray(Q_OMEGA), jnp.asarray(R), jnp.asarray(p_switch), jnp.full(J, 1e-10), jnp.full(J, 1e-10))


def simulate(n, seed, block_joint=None, block_at=None):
    """Noisy servo run in numpy: ``theta0 (J,)``, commands ``u_0..u_{n-1}`` and measurements
    ``y_1..y_n`` (each (n, J)); ``block_joint`` is fully blocked from sample ``block_at`` on."""
    rng = np.random.default_rng(seed)
    a, b = MODEL.a, MODEL.b
    theta0 = rng.uniform(-1, 1, J)
    t = np.arange(n) * DEFAULT_DT
    u = 0.6 + 0.3 * np.sin(2 * np.pi * 1.3 * t[:, None] + rng.uniform(0, 2 * np.pi, J)) + 0.05 * rng.standard_normal((n, J))
    x = np.stack([theta0, np.zeros(J)], -1)  # (J, 2)
    y = np.empty((n, J))
    for i in range(n):
        free = np.einsum("jkl,jl->jk", a, x) + b * u[i][:, None]
        free += np.stack([np.sqrt(Q_THETA), np.sqrt(Q_OMEGA)], -1) * rng.standard_normal((J, 2))
        if block_joint is not None and i >= block_at:
            free[block_joint] = (x[block_joint, 0], 0.0)
        x = free
        y[i] = x[:, 0] + np.sqrt(R) * rng.standard_normal(J)
    return theta0, u, y


def run_kalman(settings, coeffs, theta0, u, y):
    def body(state, inputs):
        yn, un = inputs
        state, nu, stat = kalman_update(settings, coeffs, state, yn, un)
        return state, (state, nu, stat)

    return jax.lax.scan(body, kalman_init(settings, theta0), (y, u))[1]


def run_imm(settings, coeffs, theta0, u, y):
    def body(state, inputs):
        yn, un = inputs
        state, p_blocked, log_odds = imm_update(settings, coeffs, state, yn, un)
        return state, (imm_estimate(state), p_blocked, log_odds)

    return jax.lax.scan(body, imm_init(settings, theta0), (y, u))[1]


def textbook_kalman(theta0, u, y, forget):
    """Kalman filter from the textbook equations, matrix form, one joint at a time."""
    n = len(y)
    means, covs, nus, stats = np.empty((n, J, 2)), np.empty((n, J, 2, 2)), np.empty((n, J)), np.empty((n, J))
    h = np.array([[1.0, 0.0]])
    for j in range(J):
        f, bvec = MODEL.a[j], MODEL.b[j][:, None]
        q, r = np.diag([Q_THETA[j], Q_OMEGA[j]]), np.array([[R[j]]])
        x, p, stat = np.array([[theta0[j]], [0.0]]), np.diag([R[j], Q_OMEGA[j]]), 1.0
        for i in range(n):
            x = f @ x + bvec * u[i, j]
            p = f @ p @ f.T + q
            s = h @ p @ h.T + r
            k = p @ h.T @ np.linalg.inv(s)
            nu = y[i, j] - (h @ x)[0, 0]
            x = x + k * nu
            p = (np.eye(2) - k @ h) @ p
            stat = forget * stat + (1 - forget) * nu**2 / s[0, 0]
            means[i, j], covs[i, j], nus[i, j], stats[i, j] = x[:, 0], p, nu, stat
    return means, covs, nus, stats


def test_kalman_matches_the_textbook_filter():
    theta0, u, y = simulate(2000, seed=1)
    state, nu, stat = jax.jit(run_kalman)(kalman_settings(), split(MODEL), theta0, u, y)
    means, covs, nus, stats = textbook_kalman(theta0, u, y, 0.98)
    np.testing.assert_allclose(state.theta, means[..., 0], rtol=0, atol=1e-10)
    np.testing.assert_allclose(state.omega, means[..., 1], rtol=0, atol=1e-10)
    for got, (k, m) in ((state.p00, (0, 0)), (state.p01, (0, 1)), (state.p11, (1, 1))):
        np.testing.assert_allclose(got, covs[..., k, m], rtol=1e-10, atol=1e-10 * np.abs(covs[..., k, m]).max())
    np.testing.assert_allclose(covs[..., 0, 1], covs[..., 1, 0], rtol=1e-10)
    np.testing.assert_allclose(nu, nus, rtol=0, atol=1e-10 * np.abs(nus).max())
    np.testing.assert_allclose(stat, stats, rtol=1e-10)
    # a healthy joint: the normalised innovation is a unit chi-square on average
    assert 0.85 < float(np.mean(np.asarray(nu) ** 2 / (covs[..., 0, 0] + R))) < 1.15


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


def test_float32_under_jit_and_vmap_follows_float64():
    runs = [simulate(600, seed=s, block_joint=0, block_at=300) for s in (3, 4)]
    theta0, u, y = (np.stack(z) for z in zip(*runs))
    cast = lambda tree: jax.tree.map(lambda a: jnp.asarray(a, jnp.float32), tree)
    ks, ims, coeffs = kalman_settings(), imm_settings(), split(MODEL)
    batched_k = jax.jit(jax.vmap(run_kalman, in_axes=(None, None, 0, 0, 0)))
    batched_i = jax.jit(jax.vmap(run_imm, in_axes=(None, None, 0, 0, 0)))
    k32 = batched_k(cast(ks), cast(coeffs), *cast((theta0, u, y)))
    k64 = batched_k(ks, coeffs, theta0, u, y)
    i32 = batched_i(cast(ims), cast(coeffs), *cast((theta0, u, y)))
    i64 = batched_i(ims, coeffs, theta0, u, y)
    assert k32[2].dtype == jnp.float32 and i32[1].dtype == jnp.float32
    for a in jax.tree.leaves((k32, i32)):
        assert np.all(np.isfinite(a))
    np.testing.assert_allclose(k32[0].theta, k64[0].theta, atol=1e-5)
    np.testing.assert_allclose(k32[0].p00, k64[0].p00, rtol=1e-3)
    np.testing.assert_allclose(k32[2], k64[2], rtol=1e-2, atol=1e-2)
    np.testing.assert_allclose(i32[0].theta, i64[0].theta, atol=1e-5)
    np.testing.assert_allclose(i32[1], i64[1], atol=1e-2)
    assert np.asarray(i32[1])[:, 350:, 0].mean() > 0.95


def test_gradient_of_the_statistic_matches_central_differences():
    theta0, u, y = simulate(400, seed=5, block_joint=2, block_at=200)
    coeffs = split(MODEL)

    def total(q_omega, r):
        settings = dataclasses.replace(kalman_settings(), q_omega=q_omega, r=r)
        return jnp.sum(run_kalman(settings, coeffs, theta0, u, y)[2])

    def blocked_total(r):
        return jnp.sum(run_imm(dataclasses.replace(imm_settings(), r=r), coeffs, theta0, u, y)[1])

    g_q, g_r = jax.jit(jax.grad(total, argnums=(0, 1)))(jnp.asarray(Q_OMEGA), jnp.asarray(R))
    g_imm = jax.jit(jax.grad(blocked_total))(jnp.asarray(R))
    for j in range(J):
        e = np.eye(J)[j]
        fd_q = (total(Q_OMEGA * (1 + 1e-5 * e), R) - total(Q_OMEGA * (1 - 1e-5 * e), R)) / (2e-5 * Q_OMEGA[j])
        fd_r = (total(Q_OMEGA, R * (1 + 1e-5 * e)) - total(Q_OMEGA, R * (1 - 1e-5 * e))) / (2e-5 * R[j])
        fd_i = (blocked_total(R * (1 + 1e-5 * e)) - blocked_total(R * (1 - 1e-5 * e))) / (2e-5 * R[j])
        np.testing.assert_allclose(g_q[j], fd_q, rtol=1e-4)
        np.testing.assert_allclose(g_r[j], fd_r, rtol=1e-4)
        np.testing.assert_allclose(g_imm[j], fd_i, rtol=1e-4, atol=1e-4 * abs(float(g_imm[j])) + 1e-6 / R[j])


@pytest.mark.parametrize(
    "change, message",
    [
        ({"q_omega": np.array([1e-6, 0.0, 1e-6])}, r"KalmanSettings.q_omega = 0 is outside its allowed range \(0, inf\).*index \(1,\)"),
        ({"q_theta": np.full(3, -1e-9)}, r"KalmanSettings.q_theta = -1e-09 is outside"),
        ({"r": np.array([1e-8, np.nan, 1e-8])}, r"KalmanSettings.r must be finite"),
        ({"r": np.ones(2)}, r"share one per-joint shape"),
        ({"forget": 1.0}, r"KalmanSettings.forget = 1 is outside its allowed range \(0, 1\)"),
        ({"forget": 0.0}, r"KalmanSettings.forget = 0 is outside its allowed range \(0, 1\)"),
    ],
)
def test_kalman_settings_are_checked(change, message):
    check_kalman(kalman_settings())
    with pytest.raises(ValueError, match=message):
        check_kalman(dataclasses.replace(kalman_settings(), **change))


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


def test_initial_covariance_and_prior_are_checked():
    with pytest.raises(ValueError, match=r"initial covariance.var_omega = 0 is outside"):
        kalman_init(kalman_settings(), np.zeros(J), var_omega=0.0)
    with pytest.raises(ValueError, match=r"imm_init p_blocked = 1.5 is outside its allowed range \[0, 1\]"):
        imm_init(imm_settings(), np.zeros(J), p_blocked=1.5)
    traced = jax.jit(lambda s: kalman_init(s, jnp.zeros(J)).p11)(kalman_settings())  # traced settings: no check, no error
    np.testing.assert_allclose(traced, Q_OMEGA)
