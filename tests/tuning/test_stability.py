"""``jaxfdi.tuning.stability``: the characteristic polynomial against numpy, the Schur-Cohn test
against eigenvalues, and the loop radii of the observer and of the plant's PI loop."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxfdi
from jaxfdi import tuning
from tuning.cases import PARAMS


@pytest.mark.parametrize("d", [2, 3, 4])
def test_char_poly_matches_numpy(d):
    m = np.random.default_rng(d).normal(size=(50, d, d))
    np.testing.assert_allclose(tuning.char_poly(jnp.asarray(m)), np.stack([np.poly(x) for x in m]), atol=1e-11)


@pytest.mark.parametrize("radius", [1.0, 0.9, 0.999])
def test_schur_cohn_agrees_with_eigenvalues(radius):
    rng = np.random.default_rng(7)
    m = rng.normal(size=(400, 3, 3)) * 0.55
    rho = np.abs(np.linalg.eigvals(m)).max(-1)
    c = np.asarray(tuning.char_poly(jnp.asarray(m)))
    k = np.asarray(tuning.schur_cohn(jnp.asarray(c / radius ** np.arange(4))))
    stable = np.all(1 - k**2 > 0, -1)
    assert 0.2 < stable.mean() < 0.8  # both kinds present
    np.testing.assert_array_equal(stable, rho < radius)


def test_stability_margins_of_observer_loops_match_spectral_radius():
    dt = PARAMS.dt
    for k_r, k_i in [(20, 200), (20, 100), (100, 600), (20, 420), (2000, 20000), (300, 3000)]:
        p = tuning.with_gains(PARAMS, k_r, k_i, 0.6)
        rho = np.asarray(jaxfdi.spectral_radius(p.observer, dt))
        for r in (0.999, 0.9943, 1.0):
            margins = np.asarray(tuning.stability_margins(p.observer, dt, r))
            np.testing.assert_array_equal(np.all(margins > 0, -1), rho < r, err_msg=f"{k_r}, {k_i}, r={r}")


def test_controller_radius_is_the_plant_pi_loop():
    # state (theta, omega, z) with v = 0: u = -kp theta + ki z, z+ = z - Ts theta
    a, b = np.asarray(PARAMS.observer.model.a), np.asarray(PARAMS.observer.model.b)
    kp, ki, dt = np.asarray(PARAMS.controller.kp), np.asarray(PARAMS.controller.ki), float(PARAMS.dt)
    expect = []
    for j in range(3):
        m = np.zeros((3, 3))
        m[:2, :2] = a[j] - np.outer(b[j], [kp[j], 0.0])
        m[:2, 2] = b[j] * ki[j]
        m[2] = [-dt, 0.0, 1.0]
        expect.append(np.abs(np.linalg.eigvals(m)).max())
    np.testing.assert_allclose(tuning.controller_radius(PARAMS), expect, rtol=1e-12)
    # this observer is slower than the plant loop on joint 1: the speed bound binds; the
    # defaults obey the paper's rule (faster than the plant) on every joint
    assert jaxfdi.spectral_radius(PARAMS.observer, PARAMS.dt)[0] > tuning.default_radius(PARAMS)[0]
    defaults = jaxfdi.default_params()
    assert np.all(np.asarray(jaxfdi.spectral_radius(defaults.observer, defaults.dt)) < tuning.default_radius(defaults))
    assert np.all(tuning.default_radius(PARAMS, rho_max=0.99) == 0.99)
