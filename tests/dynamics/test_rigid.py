"""``jaxfdi.dynamics.rigid``: the default arm and its derivation from the servos, the payload, and
the checks of the arm's parameters."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

import jaxfdi
from jaxfdi.core.plant import DEFAULT_GAIN, DEFAULT_TAU
from jaxfdi.dynamics import NOMINAL_THETA, RigidArm, check_rigid, rigid_arm, rigid_step, servo_equivalent, with_payload

DT = 1e-3


# ---------------------------------------------------------------- defaults


def test_default_lengths_are_the_arms():
    assert np.array_equal(np.asarray(rigid_arm().lengths), np.asarray(jaxfdi.Arm().lengths))


def test_defaults_reproduce_the_servo_at_the_nominal_configuration():
    tau, gain = servo_equivalent(rigid_arm(), jnp.asarray(NOMINAL_THETA))
    np.testing.assert_allclose(tau, DEFAULT_TAU, rtol=1e-2)
    np.testing.assert_allclose(gain, DEFAULT_GAIN, rtol=1e-2)
    default = RigidArm.default()
    assert all(np.array_equal(getattr(default, f.name), getattr(rigid_arm(), f.name)) for f in dataclasses.fields(RigidArm))


THETA0, OMEGA0 = np.array([1.2, -0.5, 0.8]), np.array([0.5, -1.0, 2.0])


# ---------------------------------------------------------------- checks


@pytest.mark.parametrize(
    "overrides, match",
    [
        (dict(masses=(3.0, 0.0, 1.0)), r"rigid\.masses = 0 is outside its allowed range \(0, inf\) kg \(at index \(1,\)\)"),
        (dict(masses=-1.0), r"rigid\.masses"),
        (dict(lengths=(1.0, 0.0, 0.6)), r"rigid\.lengths .*\(0, inf\) m"),
        (dict(inertia=(0.25, 0.1, 0.0)), r"rigid\.inertia .*\(0, inf\) kg m\^2"),
        (dict(com=(0.5, 0.9, 0.3)), r"rigid\.com \(joint 2\) = 0\.9 .*\[0, 0\.8\] m"),
        (dict(com=(-0.1, 0.4, 0.3)), r"rigid\.com \(joint 1\)"),
        (dict(armature=(0.1, -0.1, 0.0)), r"rigid\.armature .*\[0, inf\)"),
        (dict(viscous=-0.1), r"rigid\.viscous .*\[0, inf\) N m s/rad"),
        (dict(coulomb=(0.0, -1.0, 0.0)), r"rigid\.coulomb .*\[0, inf\) N m"),
        (dict(coulomb_width=0.0), r"rigid\.coulomb_width .*\(0, inf\) rad/s"),
        (dict(gear=0.0), r"rigid\.gear"),
        (dict(torque_constant=-1.0), r"rigid\.torque_constant"),
        (dict(resistance=0.0), r"rigid\.resistance .*ohm"),
        (dict(back_emf=-0.01), r"rigid\.back_emf"),
        (dict(gravity=-9.81), r"rigid\.gravity .*\[0, inf\) m/s\^2"),
        (dict(gravity=np.nan), r"rigid\.gravity must be finite"),
        (dict(masses=(3.0, np.inf, 1.0)), r"rigid\.masses must be finite"),
        (dict(masses=(3.0, 2.0)), r"rigid\.masses must have shape \(3,\)"),
        (dict(gravity=(9.81, 9.81, 9.81)), r"rigid\.gravity must have shape \(\)"),
        (dict(lengths=[[1.0, 0.8, 0.6]]), r"rigid\.lengths must have shape \(J,\)"),
        (dict(masses="heavy"), r"rigid\.masses must be numeric"),
        (dict(mass=1.0), r"unknown field.*'mass'"),
    ],
)
def test_bad_parameters_are_refused(overrides, match):
    with pytest.raises(ValueError, match=match):
        rigid_arm(**overrides)


def test_check_rigid_refuses_an_arm_built_by_hand():
    bad = dataclasses.replace(rigid_arm(), com=np.array([0.5, 0.4, 0.7]))
    with pytest.raises(ValueError, match=r"rigid\.com \(joint 3\)"):
        check_rigid(bad)
    with pytest.raises(ValueError, match=r"rigid\.com \(joint 3\)"):
        rigid_step(bad, THETA0, OMEGA0, np.ones(3), DT)
    checked = check_rigid(rigid_arm())
    assert isinstance(checked.masses, np.ndarray) and checked.masses.dtype == np.float64


def test_payload_moves_the_last_links_centre_of_mass_and_inertia():
    arm = rigid_arm()
    loaded = with_payload(arm, 2.0)
    m, c, inertia, length = 1.0, 0.3, 0.03, 0.6
    com = (m * c + 2.0 * length) / 3.0
    assert np.isclose(loaded.masses[-1], 3.0) and np.isclose(loaded.com[-1], com)
    assert np.isclose(loaded.inertia[-1], inertia + m * (c - com) ** 2 + 2.0 * (length - com) ** 2)
    np.testing.assert_array_equal(loaded.masses[:2], arm.masses[:2])
