"""Noisy servo runs in numpy and the Kalman / IMM settings shared by their tests."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi.core.plant import DEFAULT_DT, DEFAULT_GAIN, DEFAULT_TAU, servo_zoh
from jaxfdi.residuals import ImmSettings, KalmanSettings, imm_estimate, imm_init, imm_update, kalman_init, kalman_update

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
