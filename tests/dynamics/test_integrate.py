"""``jaxfdi.dynamics.integrate``: ``rigid_step`` and ``rollout`` against ``solve_ivp``, energy
conservation, RK4's order, brakes, gradients, dtypes, vmap and the checks of their arguments."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_lagrangian as ref
from scipy.integrate import solve_ivp

from dynamics.cases import random_arm
from jaxfdi.dynamics import DEFAULT_SUBSTEPS, NOMINAL_THETA, RigidArm, brake_torque, energy, friction, mass_matrix, motor_torque, rigid_arm, rigid_step, rollout

DT = 1e-3


def test_default_step_of_a_joint_is_the_servos_first_order_response():
    # joint 3 alone (1 and 2 braked) on a table without Coulomb friction: a first-order lag
    rigid = rigid_arm(gravity=0.0, coulomb=0.0)
    locked = jnp.array([True, True, False])
    theta, omega = jnp.asarray(NOMINAL_THETA), jnp.zeros(3)
    step = jax.jit(lambda th, om: rigid_step(rigid, th, om, jnp.array([0.0, 0.0, 1.0]), DT, DEFAULT_SUBSTEPS, locked))
    for _ in range(30):  # one time constant of joint 3
        theta, omega = step(theta, omega)
    assert float(omega[2]) == pytest.approx(1.5 * (1 - np.exp(-1)), rel=1e-3)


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
