"""The coupled rigid-body arm (``jaxfdi.dynamics``) against pinocchio and a numpy Lagrangian,
energy conservation, ``solve_ivp``, RK4's order, brakes, gradients, dtypes, vmap and checks."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_lagrangian as ref
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

import jaxfdi
from jaxfdi.core.plant import DEFAULT_GAIN, DEFAULT_TAU
from jaxfdi.dynamics import (
    DEFAULT_SUBSTEPS,
    NOMINAL_THETA,
    RigidArm,
    bias,
    brake_torque,
    check_rigid,
    energy,
    forward_dynamics,
    friction,
    mass_matrix,
    motor_torque,
    rigid_arm,
    rigid_step,
    rollout,
    servo_equivalent,
)

DT = 1e-3


def random_arm(rng, n=3) -> RigidArm:
    """An arm with random (valid) link parameters, friction and motors."""
    lengths = rng.uniform(0.3, 1.2, n)
    return rigid_arm(
        lengths=lengths,
        masses=rng.uniform(0.5, 4.0, n),
        com=lengths * rng.uniform(0.0, 1.0, n),
        inertia=rng.uniform(0.01, 0.5, n),
        armature=rng.uniform(0.0, 0.3, n),
        gravity=rng.uniform(0.0, 10.0),
        viscous=rng.uniform(0.0, 0.5, n),
        coulomb=rng.uniform(0.0, 0.5, n),
        coulomb_width=rng.uniform(0.01, 0.1, n),
        gear=rng.uniform(50.0, 150.0, n),
        torque_constant=rng.uniform(0.005, 0.05, n),
        resistance=rng.uniform(0.01, 1.0, n),
        back_emf=rng.uniform(0.005, 0.05, n),
    )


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


# ---------------------------------------------------------------- defaults


def test_default_lengths_are_the_arms():
    assert np.array_equal(np.asarray(rigid_arm().lengths), np.asarray(jaxfdi.Arm().lengths))


def test_defaults_reproduce_the_servo_at_the_nominal_configuration():
    tau, gain = servo_equivalent(rigid_arm(), jnp.asarray(NOMINAL_THETA))
    np.testing.assert_allclose(tau, DEFAULT_TAU, rtol=1e-2)
    np.testing.assert_allclose(gain, DEFAULT_GAIN, rtol=1e-2)
    default = RigidArm.default()
    assert all(np.array_equal(getattr(default, f.name), getattr(rigid_arm(), f.name)) for f in dataclasses.fields(RigidArm))


def test_default_step_of_a_joint_is_the_servos_first_order_response():
    # joint 3 alone (1 and 2 braked) on a table without Coulomb friction: a first-order lag
    rigid = rigid_arm(gravity=0.0, coulomb=0.0)
    locked = jnp.array([True, True, False])
    theta, omega = jnp.asarray(NOMINAL_THETA), jnp.zeros(3)
    step = jax.jit(lambda th, om: rigid_step(rigid, th, om, jnp.array([0.0, 0.0, 1.0]), DT, DEFAULT_SUBSTEPS, locked))
    for _ in range(30):  # one time constant of joint 3
        theta, omega = step(theta, omega)
    assert float(omega[2]) == pytest.approx(1.5 * (1 - np.exp(-1)), rel=1e-3)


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


# ---------------------------------------------------------------- integration


TABLE_FREE = dict(viscous=0.0, coulomb=0.0)  # frictionless, with gravity
THETA0, OMEGA0 = np.array([1.2, -0.5, 0.8]), np.array([0.5, -1.0, 2.0])


@pytest.fixture(scope="module")
def swing():
    """10 s of the unforced frictionless default arm at the default step."""
    arm = rigid_arm(**TABLE_FREE)
    n = 10_000
    theta, omega = rollout(arm, THETA0, OMEGA0, np.zeros((n, 3)), DT, n)
    return arm, np.asarray(theta), np.asarray(omega)


def test_energy_is_conserved_over_ten_seconds(swing):
    arm, theta, omega = swing
    e = np.asarray(jax.vmap(lambda th, om: energy(arm, th, om))(theta, omega))
    kinetic = np.asarray(jax.vmap(lambda th, om: 0.5 * om @ mass_matrix(arm, th) @ om)(theta, omega))
    drift = np.max(np.abs(e - e[0])) / abs(e[0])
    print(f"energy drift over 10 s: {drift:.3g} of E0 = {e[0]:.4g} J, {np.max(np.abs(e - e[0])) / kinetic.max():.3g} of the peak kinetic energy")
    assert np.ptp(theta[:, 0]) > 1.0  # it really swings
    assert drift < 1e-6


def test_two_seconds_match_solve_ivp(swing):
    arm, theta, omega = swing
    f = ref.plant_rhs(arm, lambda t, th, om: np.zeros(3))
    sol = solve_ivp(f, (0.0, 2.0), np.concatenate([THETA0, OMEGA0]), method="DOP853", rtol=1e-11, atol=1e-12)
    err = np.max(np.abs(theta[2000] - sol.y[:3, -1]))
    print(f"theta after 2 s against solve_ivp: {err:.3g} rad")
    assert err < 1e-6


def test_motor_driven_step_matches_solve_ivp():
    # the full plant (motors with back-EMF, smoothed Coulomb, gravity) under constant volts
    arm = rigid_arm()
    u = np.array([0.8, -0.5, 0.6])
    n = 300
    f = ref.plant_rhs(arm, lambda t, th_, om_: ref.motor_torque(arm, om_, u))
    sol = solve_ivp(f, (0.0, n * DT), np.concatenate([THETA0, np.zeros(3)]), method="DOP853", rtol=1e-11, atol=1e-12)
    # the default 2 sub-steps (measured 2.8e-7 rad: the Coulomb switch from rest) and 4 (2.5e-8)
    for substeps, tol in ((None, 1e-6), (4, 1e-7)):
        step = jax.jit(lambda th, om, s=substeps: rigid_step(arm, th, om, u, DT, s))
        th, om = jnp.asarray(THETA0), jnp.zeros(3)
        for _ in range(n):
            th, om = step(th, om)
        err = np.max(np.abs(np.asarray(th) - sol.y[:3, -1]))
        print(f"motor-driven rigid_step ({substeps or arm.substeps} sub-steps) against solve_ivp after {n * DT:g} s: {err:.3g} rad")
        assert err < tol


def test_rk4_order_of_accuracy():
    arm = rigid_arm(**TABLE_FREE, gravity=9.81)
    dt, n = 0.02, 25
    finals = {s: np.asarray(rollout(arm, THETA0, 3 * OMEGA0, np.zeros((n, 3)), dt, n, substeps=s)[0][-1]) for s in (1, 2, 4, 8)}
    subs = np.array([1, 2, 4])
    err = np.array([np.max(np.abs(finals[s] - finals[2 * s])) for s in subs])  # successive differences ~ h^4
    slope = -np.polyfit(np.log(subs), np.log(err), 1)[0]
    print(f"RK4 successive differences {err}, fitted order {slope:.3f}")
    assert 3.5 < slope < 4.5


# ---------------------------------------------------------------- brakes


def test_brake_holds_the_joint_bitwise():
    arm = rigid_arm()
    onset, n = 100, 400
    joint = 1  # joint 2 blocks
    u = jnp.broadcast_to(jnp.array([0.7, 0.9, -0.6]), (n, 3))
    lock = jnp.zeros((n, 3), bool).at[onset:, joint].set(True)

    @jax.jit
    def run(theta0):
        def step(c, x):
            th, om = rigid_step(arm, c[0], c[1], x[0], DT, DEFAULT_SUBSTEPS, x[1])
            return (th, om), (th, om)

        _, (ths, oms) = jax.lax.scan(step, (theta0, jnp.zeros(3)), (u, lock))
        return ths, oms

    ths, oms = (np.asarray(v) for v in run(jnp.asarray(NOMINAL_THETA)))
    # row k is the state after sample k; the brake engages during sample `onset`
    blocked = ths[onset - 1, joint]
    assert abs(oms[onset - 1, joint]) > 1e-3  # it was moving
    assert np.all(oms[onset:, joint] == 0.0)
    assert np.max(np.abs(ths[onset:, joint] - blocked)) <= 1e-12
    assert np.all(np.ptp(ths[onset:, [0, 2]], axis=0) > 1e-2)  # the others keep moving
    # the brake reacts the coupling torques: finite and nonzero
    torque = brake_torque(arm, ths[-1], oms[-1], motor_torque(arm, oms[-1], u[-1]) - friction(arm, oms[-1]), lock[-1])
    assert np.isfinite(torque).all() and abs(float(torque[joint])) > 0.1 and torque[0] == 0 and torque[2] == 0


def test_one_program_for_every_lock_pattern_and_parameter_set():
    traces = []

    @jax.jit
    def step(arm, theta, locked):
        traces.append(1)
        return rigid_step(arm, theta, jnp.ones(3), jnp.ones(3), DT, DEFAULT_SUBSTEPS, locked)

    a, b = rigid_arm(), random_arm(np.random.default_rng(3))
    outs = [step(arm, jnp.asarray(THETA0), jnp.asarray(lk, bool)) for arm in (a, b) for lk in ([0, 0, 0], [1, 0, 0], [0, 1, 1])]
    assert len(traces) == 1
    assert not np.allclose(outs[0][0], outs[3][0]) and outs[1][0][0] == THETA0[0]


# ---------------------------------------------------------------- gradients, dtypes, batching


def test_gradients_through_a_coupled_rollout_match_central_differences():
    arm = rigid_arm()
    n = 150
    tau0 = np.random.default_rng(1).normal(0, 3, (n, 3))
    w = jnp.array([0.3, -1.0, 0.7])

    @jax.jit
    def loss(mass2, tau, theta0):
        theta, omega = rollout(dataclasses.replace(arm, masses=jnp.asarray(arm.masses).at[1].set(mass2)), theta0, jnp.zeros(3), tau, DT, n, substeps=2)
        return theta[-1] @ w + 0.1 * omega[-1] @ w

    args = (jnp.asarray(2.0), jnp.asarray(tau0), jnp.asarray(THETA0))
    grads = jax.jit(jax.grad(loss, argnums=(0, 1, 2)))(*args)
    assert all(np.isfinite(g).all() for g in grads)
    worst = 0.0
    probes = [(0, ()), (1, (10, 0)), (1, (70, 2)), (2, (0,)), (2, (1,)), (2, (2,))]
    for argnum, index in probes:
        eps = 1e-3 if argnum == 1 else 1e-6  # a torque moves the loss little: a larger step beats the rounding noise
        lo, hi = list(args), list(args)
        lo[argnum] = args[argnum].at[index].add(-eps)
        hi[argnum] = args[argnum].at[index].add(eps)
        fd = (float(loss(*hi)) - float(loss(*lo))) / (2 * eps)
        g = float(grads[argnum][index])
        rel = abs(g - fd) / max(abs(fd), 1e-8)
        worst = max(worst, rel)
        assert rel < 1e-5, (argnum, index, g, fd)
    print(f"gradients against central differences: worst relative error {worst:.3g}")


def test_gradient_with_respect_to_the_whole_arm_is_an_arm():
    arm = rigid_arm()
    g = jax.jit(jax.grad(lambda a: jnp.sum(rigid_step(a, jnp.asarray(THETA0), jnp.ones(3), jnp.ones(3), DT, 1, jnp.array([False, True, False]))[0])))(arm)
    assert isinstance(g, RigidArm)
    assert all(np.isfinite(np.asarray(getattr(g, f.name))).all() for f in dataclasses.fields(g))
    assert float(g.masses[0]) != 0.0


def test_float32_runs_close_to_float64():
    arm = rigid_arm()
    n = 200
    tau = np.random.default_rng(2).normal(0, 2, (n, 3))
    th64, om64 = rollout(arm, THETA0, OMEGA0, tau, DT, n)
    th32, om32 = rollout(arm, THETA0.astype(np.float32), OMEGA0.astype(np.float32), tau.astype(np.float32), np.float32(DT), n)
    assert th32.dtype == jnp.float32 and om32.dtype == jnp.float32
    assert np.isfinite(th32).all() and np.isfinite(om32).all()
    np.testing.assert_allclose(th32, th64, atol=1e-4)
    np.testing.assert_allclose(om32, om64, atol=1e-3)
    step32 = rigid_step(arm, THETA0.astype(np.float32), OMEGA0.astype(np.float32), np.ones(3, np.float32), np.float32(DT))
    assert step32[0].dtype == jnp.float32


def test_vmap_equals_per_state():
    arm = rigid_arm()
    rng = np.random.default_rng(4)
    theta, omega, u = rng.uniform(-1, 1, (6, 3)), rng.normal(0, 1, (6, 3)), rng.normal(0, 1, (6, 3))
    locked = rng.random((6, 3)) < 0.3
    step = jax.jit(lambda th, om, uu, lk: rigid_step(arm, th, om, uu, DT, DEFAULT_SUBSTEPS, lk))
    bt, bo = jax.vmap(step)(theta, omega, u, locked)
    for i in range(6):
        st_, so = step(theta[i], omega[i], u[i], locked[i])
        np.testing.assert_allclose(bt[i], st_, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(bo[i], so, rtol=1e-13, atol=1e-15)
    # leading batch axes work directly too, and the pointwise functions broadcast
    np.testing.assert_allclose(step(theta, omega, u, locked)[0], bt, rtol=1e-13, atol=1e-15)
    mixed = rigid_step(arm, theta, omega[0], u[0], DT, DEFAULT_SUBSTEPS, locked)[0]  # shared omega, u: broadcast
    np.testing.assert_allclose(mixed[3], step(theta[3], omega[0], u[0], locked[3])[0], rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(mass_matrix(arm, theta)[2], mass_matrix(arm, theta[2]), rtol=1e-14)
    roll = jax.vmap(lambda th: rollout(arm, th, jnp.zeros(3), jnp.zeros((5, 3)), DT, 5)[0])(jnp.asarray(theta[:3]))
    np.testing.assert_allclose(roll[1], rollout(arm, theta[1], np.zeros(3), np.zeros((5, 3)), DT, 5)[0], rtol=1e-13)


def test_generic_joint_count():
    arm = random_arm(np.random.default_rng(5), n=2)
    th, om = rigid_step(arm, np.array([0.3, 0.2]), np.zeros(2), np.array([0.1, 0.2]), DT)
    assert th.shape == (2,) and np.isfinite(om).all()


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


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(substeps=0), r"substeps must be a positive integer"),
        (dict(substeps=2.0), r"substeps must be a positive integer"),
        (dict(dt=0.0), r"dt \(sample time\) must be a finite number > 0"),
        (dict(dt=np.nan), r"dt \(sample time\)"),
        (dict(theta=np.zeros(2)), r"theta must have shape \(\.\.\., 3\)"),
        (dict(u=np.zeros((2, 4))), r"u must have shape \(\.\.\., 3\)"),
        (dict(locked=np.zeros(3)), r"locked must be a boolean array"),
    ],
)
def test_bad_step_arguments_are_refused(kwargs, match):
    args = dict(theta=THETA0, omega=OMEGA0, u=np.ones(3), dt=DT, substeps=DEFAULT_SUBSTEPS, locked=None) | kwargs
    with pytest.raises(ValueError, match=match):
        rigid_step(rigid_arm(), **args)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(tau=np.zeros((4, 3))), r"tau must have shape \(5, 3\)"),
        (dict(theta0=np.zeros((1, 3))), r"theta0 must have shape \(3,\)"),
        (dict(n_steps=0), r"n_steps must be a positive integer"),
        (dict(locked=np.zeros(2, bool)), r"locked must have shape \(3,\)"),
        (dict(substeps=-1), r"substeps"),
    ],
)
def test_bad_rollout_arguments_are_refused(kwargs, match):
    args = dict(theta0=THETA0, omega0=OMEGA0, tau=np.zeros((5, 3)), dt=DT, n_steps=5) | kwargs
    with pytest.raises(ValueError, match=match):
        rollout(rigid_arm(), **args)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_small_angle_cosine_and_sine_are_exact_to_the_dtype(dtype):
    from jaxfdi.dynamics.chain import cos_sin_small

    d = np.linspace(-0.2, 0.2, 20001).astype(dtype)
    c, s = cos_sin_small(jnp.asarray(d))
    eps = np.finfo(dtype).eps  # the float32 polynomials are shorter (degree 6 and 7)
    np.testing.assert_allclose(np.asarray(c, np.float64), np.cos(d.astype(np.float64)), rtol=0, atol=eps)
    np.testing.assert_allclose(np.asarray(s, np.float64), np.sin(d.astype(np.float64)), rtol=0, atol=eps)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-4.0, 4.0), min_size=3, max_size=3))
def test_geometry_composed_from_joint_turns_equals_the_library_geometry(theta):
    from jaxfdi.dynamics.chain import geometry, geometry_of_turns

    th = tuple(jnp.asarray(t, jnp.float64) for t in theta)
    direct = geometry(th, need_sin_abs=True)
    composed = geometry_of_turns(tuple((jnp.cos(t), jnp.sin(t)) for t in th), need_sin_abs=True)
    for a, b in zip(jax.tree_util.tree_leaves(direct), jax.tree_util.tree_leaves(composed)):
        np.testing.assert_allclose(float(b), float(a), rtol=0, atol=8 * np.finfo(np.float64).eps)
