"""The coupled rigid-body arm's equations (``jaxfdi.dynamics.chain``) against pinocchio and a numpy
Lagrangian: mass matrix, bias, friction, forward dynamics and brake torque with locked joints,
energy, and the geometry composed from joint turns."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_lagrangian as ref
from hypothesis import given, settings
from hypothesis import strategies as st

from dynamics.cases import random_arm
from jaxfdi.dynamics import bias, brake_torque, energy, forward_dynamics, friction, mass_matrix, motor_torque, rigid_arm


def random_states(rng, n_states=12, n=3):
    """``(arm, theta, omega, tau, locked)`` cases: the default arm, random arms, J = 2 and 4."""
    cases = []
    for s in range(n_states):
        j = (2, 4)[s % 2] if s >= n_states - 4 else n
        arm = rigid_arm() if s == 0 else random_arm(rng, j)
        locked = rng.random(j) < 0.4
        cases.append((arm, rng.uniform(-np.pi, np.pi, j), rng.normal(0, 2, j), rng.normal(0, 10, j), locked))
    return cases


CASES = random_states(np.random.default_rng(7))


def close(a, b, tol=1e-9):
    """Max error of ``a`` against ``b``, relative to the scale of ``b`` (at least 1)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    err = float(np.max(np.abs(a - b)) / max(1.0, float(np.max(np.abs(b)))))
    assert err < tol, err
    return err


# ---------------------------------------------------------------- against pinocchio and numpy


def pinocchio_model(pin, p, locked=None, theta=None):
    """A chain of revolute-z joints with the arm's links, gravity along -y and the armature.

    With ``locked`` (and ``theta``), the locked joints are frozen at their angles: the link
    hangs on the last free joint through a fixed placement, so the model is the reduced one
    (``pin.buildReducedModel`` crashes in pinocchio 4.1's Python bindings).
    """
    q = ref.params(p)
    n = len(q["lengths"])
    locked = np.zeros(n, bool) if locked is None else locked
    model = pin.Model()
    parent, above = 0, pin.SE3.Identity()  # placement of the current link frame in the parent joint's frame
    for i in range(n):
        place = above * pin.SE3(np.eye(3), np.array([q["lengths"][i - 1] if i else 0.0, 0.0, 0.0]))
        if locked[i]:
            above = place * pin.SE3(pin.utils.rotate("z", theta[i]), np.zeros(3))
        else:
            parent, above = model.addJoint(parent, pin.JointModelRZ(), place, f"joint{i + 1}"), pin.SE3.Identity()
        inertia = np.diag([q["inertia"][i]] * 3)  # only zz acts in the plane
        model.appendBodyToJoint(parent, pin.Inertia(q["masses"][i], np.array([q["com"][i], 0.0, 0.0]), inertia), above)
    model.gravity.linear = np.array([0.0, -q["gravity"], 0.0])
    model.armature = q["armature"][~locked]
    return model


def test_chain_matches_pinocchio():
    pin = pytest.importorskip("pinocchio")
    worst = {}
    for arm, theta, omega, tau, locked in CASES:
        model = pinocchio_model(pin, arm)
        data = model.createData()
        m = pin.crba(model, data, theta)
        m = np.triu(m) + np.triu(m, 1).T
        h = pin.rnea(model, data, theta, omega, 0 * omega)
        free = ~locked
        a_locked = np.zeros_like(theta)
        a_locked[free] = np.linalg.solve(m[np.ix_(free, free)], (tau - h)[free])
        brake = np.where(locked, pin.rnea(model, data, theta, omega, a_locked) - tau, 0.0)
        checks = {
            "mass_matrix": (mass_matrix(arm, theta), m),
            "bias": (bias(arm, theta, omega), h),
            "forward_dynamics": (forward_dynamics(arm, theta, omega, tau), pin.aba(model, data, theta, omega, tau)),
            "forward_dynamics_locked": (forward_dynamics(arm, theta, omega, tau, locked), a_locked),
            "brake_torque": (brake_torque(arm, theta, omega, tau, locked), brake),
        }
        for name, (ours, theirs) in checks.items():
            worst[name] = max(worst.get(name, 0.0), close(ours, theirs))
        if locked.any() and free.any():  # pinocchio's own reduced model, locked joints at rest
            reduced = pinocchio_model(pin, arm, locked, theta)
            om0 = np.where(locked, 0.0, omega)
            a_red = pin.aba(reduced, reduced.createData(), theta[free], omega[free], tau[free])
            worst["reduced_model"] = max(worst.get("reduced_model", 0.0), close(np.asarray(forward_dynamics(arm, theta, om0, tau, locked))[free], a_red))
    print("max relative error against pinocchio:", worst)


def test_reference_derivative_is_exact():
    # the numpy reference's analytic dM/dtheta against complex-step differentiation
    for arm, theta, *_ in CASES[:4]:
        dm = ref.mass_matrix_derivative(arm, theta)
        for k in range(len(theta)):
            step = np.zeros(len(theta), complex)
            step[k] = 1e-30j
            np.testing.assert_allclose(ref.mass_matrix(arm, theta + step).imag / 1e-30, dm[k], atol=1e-13)


def test_chain_matches_numpy_lagrangian():
    worst = {}
    for arm, theta, omega, tau, locked in CASES:
        checks = {
            "mass_matrix": (mass_matrix(arm, theta), ref.mass_matrix(arm, theta)),
            "bias": (bias(arm, theta, omega), ref.bias(arm, theta, omega)),
            "forward_dynamics": (forward_dynamics(arm, theta, omega, tau), ref.forward_dynamics(arm, theta, omega, tau)),
            "forward_dynamics_locked": (forward_dynamics(arm, theta, omega, tau, locked), ref.forward_dynamics(arm, theta, omega, tau, locked)),
            "brake_torque": (brake_torque(arm, theta, omega, tau, locked), ref.brake_torque(arm, theta, omega, tau, locked)),
            "friction": (friction(arm, omega), ref.friction(arm, omega)),
            "motor_torque": (motor_torque(arm, omega, tau), ref.motor_torque(arm, omega, tau)),
            "energy": (energy(arm, theta, omega), ref.energy(arm, theta, omega)),
        }
        for name, (ours, theirs) in checks.items():
            worst[name] = max(worst.get(name, 0.0), close(ours, theirs))
    print("max relative error against the numpy Lagrangian:", worst)


def test_all_locked_and_all_free():
    arm, theta, omega, tau, _ = CASES[1]
    np.testing.assert_array_equal(forward_dynamics(arm, theta, omega, tau, np.ones(3, bool)), np.zeros(3))
    np.testing.assert_allclose(brake_torque(arm, theta, omega, tau, np.ones(3, bool)), bias(arm, theta, omega) - tau, atol=1e-12)
    np.testing.assert_array_equal(brake_torque(arm, theta, omega, tau, np.zeros(3, bool)), np.zeros(3))
    np.testing.assert_allclose(forward_dynamics(arm, theta, omega, tau, np.zeros(3, bool)), forward_dynamics(arm, theta, omega, tau), atol=1e-13)


@settings(max_examples=40, deadline=None)
@given(
    theta=st.lists(st.floats(-10, 10), min_size=3, max_size=3),
    omega=st.lists(st.floats(-5, 5), min_size=3, max_size=3),
    seed=st.integers(0, 2**16),
)
def test_mass_matrix_spd_and_power_balance(theta, omega, seed):
    arm = random_arm(np.random.default_rng(seed))
    theta, omega = np.asarray(theta), np.asarray(omega)
    m = np.asarray(mass_matrix(arm, theta))
    np.testing.assert_allclose(m, m.T, atol=1e-14)
    assert np.linalg.eigvalsh(m).min() > 0
    # dE/dt = omega . tau along the frictionless dynamics: the bias is consistent with M and V
    tau = np.random.default_rng(seed + 1).normal(0, 5, 3)
    acc = forward_dynamics(arm, theta, omega, tau)
    _, de_dt = jax.jvp(lambda th, om: energy(arm, th, om), (jnp.asarray(theta), jnp.asarray(omega)), (jnp.asarray(omega), acc))
    assert float(de_dt) == pytest.approx(float(omega @ tau), abs=1e-9 * (1 + abs(float(omega @ tau))))


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-4.0, 4.0), min_size=3, max_size=3))
def test_geometry_composed_from_joint_turns_equals_the_library_geometry(theta):
    from jaxfdi.dynamics.chain import geometry, geometry_of_turns

    th = tuple(jnp.asarray(t, jnp.float64) for t in theta)
    direct = geometry(th, need_sin_abs=True)
    composed = geometry_of_turns(tuple((jnp.cos(t), jnp.sin(t)) for t in th), need_sin_abs=True)
    for a, b in zip(jax.tree_util.tree_leaves(direct), jax.tree_util.tree_leaves(composed)):
        np.testing.assert_allclose(float(b), float(a), rtol=0, atol=8 * np.finfo(np.float64).eps)
