"""``jaxfdi.residuals.observer.ObserverSettings``: the paper's observer behind the protocol, run
sample by sample against the equations written out in numpy (eq. 3-5, float64)."""

import jax.numpy as jnp
import numpy as np

import jaxfdi
from jaxfdi.dynamics import rigid_arm
from jaxfdi.plants import step_consts
from jaxfdi.residuals import ObserverSettings, default_generator


def test_the_update_is_eq_3_to_5_and_the_state_starts_at_rest():
    params = jaxfdi.default_params(k_r=(20.0, 30.0, 25.0), k_i=(200.0, 300.0, 250.0))
    fdi, dt = params.observer, float(params.dt)
    g = ObserverSettings.default(3)
    assert g == ObserverSettings() and default_generator("observer", 3) == g
    g.check(fdi.model, 3, dt, False)  # any model and output set: nothing to refuse
    a, b = np.asarray(fdi.model.a), np.asarray(fdi.model.b)
    kr, ki = np.asarray(fdi.k_r), np.asarray(fdi.k_i)
    rng = np.random.default_rng(0)
    theta0 = np.array([0.3, 0.8, 0.5])
    y = theta0 + np.cumsum(rng.normal(0, 1e-3, (40, 3)), 0)
    u = rng.normal(0, 1.0, (40, 3))
    consts = g.consts(fdi.model, step_consts(fdi.model), dt)
    state = g.init(fdi.model, consts, jnp.asarray(theta0))
    xm, q = np.stack([theta0, np.zeros(3)], -1), np.zeros(3)  # (J, 2) model state and the integral
    np.testing.assert_array_equal(np.asarray(state[0][0]), theta0)
    assert not np.any(np.asarray(state[0][1])) and not np.any(np.asarray(state[1]))
    for n in range(40):
        assert np.allclose(np.asarray(g.angle(state)), xm[:, 0], rtol=0, atol=1e-13)  # the model angle y_m
        state, x_c1 = g.update(fdi, consts, state, jnp.asarray(y[n]), jnp.asarray(u[n]), dt)
        want = kr * (y[n] - xm[:, 0]) + ki * q  # eq. 4
        np.testing.assert_allclose(np.asarray(x_c1), want, rtol=1e-12, atol=1e-12)
        q = q + dt * (y[n] - xm[:, 0])  # eq. 5
        xm = np.einsum("jkl,jl->jk", a, xm) + b * (u[n] + want)[:, None]  # eq. 3, driven by u + x_c1
    np.testing.assert_allclose(np.asarray(state[1]), q, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(np.stack([np.asarray(c) for c in state[0]], -1), xm, rtol=1e-12, atol=1e-13)


def test_element_wise_on_the_servos_only():
    g = ObserverSettings()
    assert g.elementwise(jaxfdi.default_params().observer.model) and not g.elementwise(rigid_arm())
    assert g.observer_loop and g.offset_estimate and len(g.threshold) == 3
