"""``jaxfdi.residuals.parity``: the parity relation of the order-2 servo model against the model
matrices in numpy (float64): exact on the healthy model whatever it is driven with, an input
offset read in volts through the window, and the check of the window."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxfdi.core.plant import servo_zoh, split
from jaxfdi.residuals import ParitySettings
from jaxfdi.residuals.parity import check_parity, parity_coefficients, parity_init, parity_residual, parity_update

MODEL = servo_zoh(np.array([0.05, 0.04, 0.03]), np.array([1.0, 1.2, 1.5]), 1e-3)


def run_servo(theta0, u, offset, onset):
    """The nominal servos in numpy from rest at ``theta0``, as the simulator samples them: the
    reading ``y_n = x_n[0]``, then ``x_{n+1} = a x_n + b (u_n + d_n)`` with the input offset
    ``d_n`` (V) from sample ``onset`` on. Returns ``y_0..y_{N-1}``."""
    a, b = np.asarray(MODEL.a), np.asarray(MODEL.b)
    x = np.stack([theta0, np.zeros(3)], -1)
    y = []
    for n, un in enumerate(u):
        y.append(x[:, 0].copy())
        x = np.einsum("jkl,jl->jk", a, x) + b * (un + (offset if n >= onset else 0.0))[:, None]
    return np.asarray(y)


def test_the_coefficients_are_cayley_hamilton_and_the_markov_parameters():
    tr, det, h1, h2, g = (np.asarray(v) for v in parity_coefficients(split(MODEL)))
    a, b = np.asarray(MODEL.a), np.asarray(MODEL.b)
    np.testing.assert_allclose(tr, np.trace(a, axis1=-2, axis2=-1), rtol=1e-15)
    np.testing.assert_allclose(det, np.linalg.det(a), rtol=1e-12)
    np.testing.assert_allclose(h1, b[:, 0], rtol=1e-15)  # c b
    np.testing.assert_allclose(h2, np.einsum("jkl,jl->jk", a, b)[:, 0] - tr * b[:, 0], rtol=1e-9)  # c a b - tr(a) c b
    np.testing.assert_allclose(g, h1 + h2, rtol=1e-15)


def test_the_relation_is_exact_on_the_healthy_model_and_reads_an_input_offset():
    settings = ParitySettings(forget=jnp.asarray(0.9))
    pc = parity_coefficients(split(MODEL))
    theta0 = np.array([0.2, -0.4, 1.0])
    u = np.random.default_rng(0).normal(0, 2.0, (60, 3))
    offset, onset = np.array([0.3, 0.0, -0.5]), 30  # V, from sample 30 of the commands
    y = run_servo(theta0, u, offset, onset)
    state = parity_init(theta0)
    rs, es = [], []
    for n in range(60):
        rs.append(np.asarray(parity_residual(pc, state, jnp.asarray(y[n]))))  # from y_n and the two samples before
        state, e = parity_update(settings, pc, state, jnp.asarray(y[n]), jnp.asarray(u[n]))
        es.append(np.asarray(e))
    rs, es = np.asarray(rs), np.asarray(es)
    h1, g = np.asarray(pc[2]), np.asarray(pc[4])
    # healthy windows (no offset in u_{n-1}, u_{n-2}), the rest before n = 0 included: zero to rounding
    assert np.abs(rs[: onset + 1]).max() < 1e-12
    # the offset in u_{n-1} only moves r by h1 d; in both, by (h1 + h2) d = g d: r / g reads d in V
    np.testing.assert_allclose(rs[onset + 1], h1 * offset, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rs[onset + 2 :] / g, np.broadcast_to(offset, rs[onset + 2 :].shape), rtol=0, atol=1e-9)
    # the window: e_n = f e_{n-1} + (1 - f) r_n / g
    want, e = [], np.zeros(3)
    for r in rs:
        e = 0.9 * e + 0.1 * r / g
        want.append(e)
    np.testing.assert_allclose(es, np.asarray(want), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("forget", [0.0, 1.0, np.nan])
def test_the_window_is_checked(forget):
    with pytest.raises(ValueError, match="ParitySettings.forget"):
        check_parity(ParitySettings(forget=np.float64(forget)))
    check_parity(ParitySettings.default(3))
