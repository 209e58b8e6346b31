"""``jaxfdi.core.observer``: the FDI loop of the default gains is stable, and its loop matrix is the
observer's update equations."""

import numpy as np

import jaxfdi

# the reference comparisons use explicit parameters, not the defaults (which may be re-tuned)
PARAMS = jaxfdi.default_params(kp=30.0, ki=150.0, u_max=12.0, k_r=20.0, k_i=200.0, threshold=0.6, hold=5, effort_gain=0.1, effort_pole=0.98)


def test_default_loops_are_stable():
    rho = np.asarray(jaxfdi.spectral_radius(PARAMS.observer, PARAMS.dt))
    assert np.all(rho < 1) and np.all(rho > 0.9)
    # explicit check of the loop matrix against the update equations
    m = np.asarray(jaxfdi.loop_matrix(PARAMS.observer, PARAMS.dt))[0]
    a, b = PARAMS.observer.model.a[0], PARAMS.observer.model.b[0]
    kr, ki = PARAMS.observer.k_r[0], PARAMS.observer.k_i[0]
    xm, q = np.array([0.3, -1.0]), 0.2
    nxt = a @ xm + b * (kr * (0 - xm[0]) + ki * q)
    np.testing.assert_allclose(m @ np.r_[xm, q], np.r_[nxt, q - PARAMS.dt * xm[0]], atol=1e-14)
