"""The Kalman residual generator (``jaxfdi.residuals.kalman``) against a textbook Kalman filter in
numpy matrix form; gradients against central differences; float32 under jit and vmap; the
settings' checks."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxfdi.core.plant import split
from jaxfdi.residuals import check_kalman, imm_init, kalman_init
from residuals.cases import MODEL, Q_OMEGA, Q_THETA, J, R, imm_settings, kalman_settings, run_imm, run_kalman, simulate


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


def test_initial_covariance_and_prior_are_checked():
    with pytest.raises(ValueError, match=r"initial covariance.var_omega = 0 is outside"):
        kalman_init(kalman_settings(), np.zeros(J), var_omega=0.0)
    with pytest.raises(ValueError, match=r"imm_init p_blocked = 1.5 is outside its allowed range \[0, 1\]"):
        imm_init(imm_settings(), np.zeros(J), p_blocked=1.5)
    traced = jax.jit(lambda s: kalman_init(s, jnp.zeros(J)).p11)(kalman_settings())  # traced settings: no check, no error
    np.testing.assert_allclose(traced, Q_OMEGA)
