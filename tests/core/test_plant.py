"""``jaxfdi.core.plant``: the joint servos' exact zero-order-hold discretisation against
``scipy.signal.cont2discrete``, generic LTI joints, and a third-order plant in the simulator."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.signal

import jaxfdi

# the reference comparisons use explicit parameters, not the defaults (which may be re-tuned)
PARAMS = jaxfdi.default_params(kp=30.0, ki=150.0, u_max=12.0, k_r=20.0, k_i=200.0, threshold=0.6, hold=5, effort_gain=0.1, effort_pole=0.98)


@pytest.mark.parametrize("dt", [1e-3, 5e-3])
def test_servo_zoh_matches_scipy_cont2discrete(dt):
    tau, gain = np.array([0.05, 0.04, 0.03]), np.array([1.0, 1.2, 1.5])
    model = jaxfdi.servo_zoh(tau, gain, dt)
    a, b = jaxfdi.servo_matrices(tau, gain)
    for j in range(3):
        ad, bd, *_ = scipy.signal.cont2discrete((a[j], b[j][:, None], np.eye(2), np.zeros((2, 1))), dt, method="zoh")
        np.testing.assert_allclose(model.a[j], ad, rtol=0, atol=1e-14)
        np.testing.assert_allclose(model.b[j], bd[:, 0], rtol=1e-12, atol=1e-16)
    ad_gen, bd_gen = jaxfdi.zoh(a, b, dt)
    np.testing.assert_allclose(ad_gen, model.a, atol=1e-14)
    np.testing.assert_allclose(bd_gen, model.b, rtol=1e-11, atol=1e-16)


def test_lti_joints_third_order_with_angle_last():
    # velocity, current, angle: the angle is state 2 and must be moved to position 0
    a = np.array([[-2.0, 5.0, 0.0], [-1.0, -50.0, 0.0], [1.0, 0.0, 0.0]])
    b = np.array([0.0, 40.0, 0.0])
    c = np.array([0.0, 0.0, 1.0])
    model = jaxfdi.lti_joints(np.stack([a] * 3), np.stack([b] * 3), c, 1e-3)
    ad, bd, *_ = scipy.signal.cont2discrete((a, b[:, None], c[None], np.zeros((1, 1))), 1e-3, method="zoh")
    perm = [2, 0, 1]
    np.testing.assert_allclose(model.a[0], ad[np.ix_(perm, perm)], atol=1e-13)
    np.testing.assert_allclose(model.b[0], bd[perm, 0], atol=1e-15)
    with pytest.raises(ValueError, match="unit vector"):
        jaxfdi.lti_joints(a, b, np.array([0.5, 0.0, 0.5]), 1e-3)


def test_third_order_plant_runs_and_matches_its_healthy_model():
    a = np.array([[0.0, 1.0, 0.0], [0.0, -2.0, 5.0], [0.0, -1.0, -50.0]])
    b = np.array([0.0, 0.0, 40.0])
    model = jaxfdi.lti_joints(np.stack([a] * 3), np.stack([b] * 3), np.array([1.0, 0.0, 0.0]), 1e-3)
    params = dataclasses.replace(PARAMS, observer=dataclasses.replace(PARAMS.observer, model=model))
    sc = jaxfdi.make_scenarios([0.1, 0.2, 0.3], [0.5, 0.6, 0.7], plant=model)
    m, tr = jaxfdi.simulate(sc, params=params, n_steps=800, record=True, dtype=jnp.float64)
    assert np.max(np.abs(np.asarray(tr.x_c1))) < 1e-12  # model == plant: no correction needed
    assert abs(float(tr.theta[-1, 2]) - float(tr.setpoint[-1, 2])) < 0.05
    assert not bool(m.false_alarm)
