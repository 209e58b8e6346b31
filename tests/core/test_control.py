"""``jaxfdi.core.control``: the minimum-jerk and quintic moves against their boundary conditions
and derivatives, and the PI controller's anti-windup."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxfdi.core.control import PIGains, minimum_jerk, pi_control, quintic_move


def test_minimum_jerk_profile():
    t = np.linspace(0, 2, 2001)
    v = np.asarray(jax.vmap(lambda tt: minimum_jerk(jnp.zeros(1), jnp.ones(1), 0.5, 1.0, tt))(t))[:, 0]
    assert v[0] == 0 and v[-1] == 1 and np.all(np.diff(v) >= -1e-15)
    mid = np.argmin(np.abs(t - 1.0))
    assert abs(v[mid] - 0.5) < 1e-12
    vel = np.gradient(v, t)
    assert abs(vel[np.argmin(np.abs(t - 0.5))]) < 1e-3 and abs(vel[np.argmin(np.abs(t - 1.5))]) < 1e-3
    assert abs(vel.max() - 1.875) < 1e-3  # peak speed 15/8 of the mean


def test_pi_anti_windup_clamps_integrator():
    gains = PIGains(kp=jnp.array([10.0]), ki=jnp.array([30.0]), u_max=jnp.array([12.0]))
    u, z = pi_control(gains, jnp.array([2.0]), jnp.array([0.5]), 1e-3)  # unsat = 35 V, error pushes up
    assert float(u[0]) == 12.0 and float(z[0]) == 0.5
    u, z = pi_control(gains, jnp.array([-0.1]), jnp.array([0.5]), 1e-3)  # error pulls back: integrate
    assert float(u[0]) == 12.0 and np.isclose(float(z[0]), 0.5 - 1e-4)
    u, z = pi_control(gains, jnp.array([0.1]), jnp.array([0.0]), 1e-3)
    assert np.isclose(float(u[0]), 1.0) and np.isclose(float(z[0]), 1e-4)


@pytest.mark.parametrize("rate,accel", [(0.0, 0.0), (1.3, -4.0), (-0.7, 9.0)])
def test_quintic_move_meets_its_boundary_conditions(rate, accel):
    start, goal, t0, T = jnp.array([0.2]), jnp.array([1.1]), 0.3, 0.8
    f = lambda t: quintic_move(start, jnp.array([rate]), jnp.array([accel]), goal, t0, T, t, derivatives=True)  # noqa: E731
    (p0, v0, a0), (p1, v1, a1) = f(t0), f(t0 + T)
    np.testing.assert_allclose([p0[0], v0[0], a0[0]], [0.2, rate, accel], atol=1e-12)
    np.testing.assert_allclose([p1[0], v1[0], a1[0]], [1.1, 0.0, 0.0], atol=1e-12)
    # the derivatives are the derivatives of the position (central differences)
    t, eps = t0 + 0.37 * T, 1e-6
    pos = lambda tt: quintic_move(start, jnp.array([rate]), jnp.array([accel]), goal, t0, T, tt)[0]  # noqa: E731
    _, vel, acc = f(t)
    assert float(vel[0]) == pytest.approx(float((pos(t + eps) - pos(t - eps)) / (2 * eps)), rel=1e-6)
    e2 = 1e-4  # the second difference needs a wider step against rounding
    assert float(acc[0]) == pytest.approx(float((pos(t + e2) - 2 * pos(t) + pos(t - e2)) / e2**2), rel=1e-6)
    if rate == 0 and accel == 0:  # from rest it is the minimum-jerk move
        for tt in np.linspace(0, 1.5, 31):
            assert float(pos(tt)) == pytest.approx(float(minimum_jerk(start, goal, t0, T, tt)[0]), abs=1e-14)
