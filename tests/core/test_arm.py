"""``jaxfdi.core.arm``: forward kinematics and the Jacobian against closed forms and finite
differences; bad arms are refused."""

import jax
import numpy as np
import pytest

import jaxfdi

ARM = jaxfdi.Arm()


def test_forward_kinematics_and_jacobian():
    rng = np.random.default_rng(0)
    theta = rng.uniform(-1, 2, (5, 3))
    tip = np.asarray(jaxfdi.forward_kinematics(ARM, theta))
    pts = np.asarray(jaxfdi.joint_positions(ARM, theta))
    assert pts.shape == (5, 4, 2)
    np.testing.assert_allclose(pts[:, -1], tip, atol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(np.diff(pts, axis=1), axis=-1), np.broadcast_to(ARM.lengths, (5, 3)), atol=1e-14)
    phi = np.cumsum(theta, -1)
    np.testing.assert_allclose(tip[:, 0], (ARM.lengths * np.cos(phi)).sum(-1), atol=1e-14)
    jac = np.asarray(jaxfdi.jacobian(ARM, theta))
    eps = 1e-6
    for i in range(3):
        d = np.zeros(3)
        d[i] = eps
        fd = (np.asarray(jaxfdi.forward_kinematics(ARM, theta + d)) - np.asarray(jaxfdi.forward_kinematics(ARM, theta - d))) / (2 * eps)
        np.testing.assert_allclose(jac[..., i], fd, atol=1e-8)
    np.testing.assert_allclose(jac, np.asarray(jax.vmap(jax.jacfwd(lambda t: jaxfdi.forward_kinematics(ARM, t)))(theta)), atol=1e-13)
    assert np.allclose(np.asarray(jaxfdi.forward_kinematics(ARM, np.zeros(3))), [2.4, 0.0])


# --- input validation ------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(lengths=(1.0, -0.8, 0.6)), "arm.lengths"),
        (dict(lengths=(1.0, np.nan, 0.6)), "arm.lengths"),
        (dict(lower=(0.0, 1.0, 0.0), upper=(1.0, 0.5, 1.0)), "joint 2 has lower"),
    ],
)
def test_bad_arm(kwargs, match):
    with pytest.raises(ValueError, match=match):
        jaxfdi.Arm(**kwargs)


def test_turns_onto_recovers_one_wrong_joint_angle():
    """Where only joint i's reading is off by delta, the turn at joint i that brings T(reading)
    onto the true tip is delta (the virtual encoder's correction), for every i."""
    from jaxfdi.core.arm import turns_onto

    rng = np.random.default_rng(3)
    for _ in range(20):
        theta = rng.uniform(-1.5, 1.5, 3)
        tip = np.asarray(jaxfdi.forward_kinematics(ARM, theta))
        for i in range(3):
            delta = rng.uniform(-0.3, 0.3)
            reading = theta.copy()
            reading[i] -= delta
            turns = np.asarray(turns_onto(jaxfdi.joint_positions(ARM, reading), tip))
            np.testing.assert_allclose(turns[i], delta, atol=1e-12)
