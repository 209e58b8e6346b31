"""The generalized momentum observer (``jaxfdi.residuals.momentum``): exact-model silence, an
external torque, a blocked joint, the servo analogue, gradients and the gain checks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxfdi.core.plant import plant_step, servo_zoh, split
from jaxfdi.dynamics import NOMINAL_THETA, bias, brake_torque, forward_dynamics, friction, motor_torque, rigid_arm, rigid_step
from jaxfdi.residuals.momentum import (
    MomentumSettings,
    check_momentum,
    momentum,
    momentum_init,
    momentum_rate,
    momentum_settings,
    momentum_update,
    servo_momentum_init,
    servo_momentum_update,
)

DT = 1e-3
N = 2000  # 2 s
K_O = 50.0  # 1/s: time constant 20 ms = 20 samples
ARM = rigid_arm()
TH0 = jnp.asarray(NOMINAL_THETA)
OM0 = jnp.zeros(3)


def k_u(arm):
    return jnp.asarray(arm.gear * arm.torque_constant / arm.resistance)


def voltages(arm, n=N):
    """1.5-3 Hz sines about the voltage that holds the arm against gravity at ``TH0``: the
    joints swing by a few tenths of a radian and reverse (Coulomb friction switches)."""
    t = np.arange(n) * DT
    sines = np.stack([0.8 * np.sin(2 * np.pi * 1.5 * t), 0.6 * np.sin(2 * np.pi * 2.0 * t + 0.5), 0.5 * np.sin(2 * np.pi * 3.0 * t + 1.0)], -1)
    return jnp.asarray(sines) + (bias(arm, TH0, OM0) / k_u(arm))[None]


def rk4_plant(arm, theta, omega, u, tau_ext, dt, substeps):
    """The test's own plant sample: RK4 on ``forward_dynamics`` with the motor, friction and an
    external joint torque (independent of ``rigid_step``'s element-wise code)."""

    def f(th, om):
        tq = motor_torque(arm, om, u) - friction(arm, om) + tau_ext
        return om, forward_dynamics(arm, th, om, tq)

    h = dt / substeps
    for _ in range(substeps):
        k1 = f(theta, omega)
        k2 = f(theta + h / 2 * k1[0], omega + h / 2 * k1[1])
        k3 = f(theta + h / 2 * k2[0], omega + h / 2 * k2[1])
        k4 = f(theta + h * k3[0], omega + h * k3[1])
        theta = theta + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        omega = omega + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    return theta, omega


@jax.jit
def run_external(arm, k_o, u, tau_ext):
    """Observer on the test's RK4 plant with a constant external torque: r (n, J)."""
    settings = MomentumSettings(k_o)

    def step(carry, un):
        th, om, st = carry
        st, r = momentum_update(arm, settings, st, th, om, un, DT)
        th, om = rk4_plant(arm, th, om, un, tau_ext, DT, arm.substeps)
        return (th, om, st), r

    _, r = jax.lax.scan(step, (TH0, OM0, momentum_init(arm, settings, TH0, OM0)), u)
    return r


@jax.jit
def run_locked(arm, k_o, u, lock_at):
    """Observer on ``rigid_step`` with joint 2 braked from sample ``lock_at``: (r, brake, omega)."""
    settings = MomentumSettings(k_o)

    def step(carry, xs):
        th, om, st = carry
        n, un = xs
        locked = (jnp.arange(3) == 1) & (n >= lock_at)
        st, r = momentum_update(arm, settings, st, th, om, un, DT)
        brake = brake_torque(arm, th, om, motor_torque(arm, om, un) - friction(arm, om), locked)
        th, om = rigid_step(arm, th, om, un, DT, locked=locked)
        return (th, om, st), (r, brake, om)

    _, out = jax.lax.scan(step, (TH0, OM0, momentum_init(arm, settings, TH0, OM0)), (jnp.arange(u.shape[0]), u))
    return out


def first_order(x, g):
    """``y_{n+1} = y_n + g (x_n - y_n)``, ``y_0 = 0``: the residual's ideal discrete filter."""
    y, out = np.zeros(x.shape[1:]), []
    for xn in np.asarray(x):
        out.append(y.copy())
        y = y + g * (xn - y)
    return np.asarray(out)


K3 = jnp.full(3, K_O)


@pytest.mark.parametrize("coulomb", [0.0, None], ids=["frictionless", "friction"])
def test_fault_free_exact_model_is_silent(coulomb):
    arm = rigid_arm(viscous=0.0, coulomb=0.0) if coulomb == 0.0 else ARM
    r = run_external(arm, K3, voltages(arm), jnp.zeros(3))
    assert r.shape == (N, 3)
    assert float(jnp.max(jnp.abs(r))) < 1e-9  # measured: 2.2e-13 (rounding of p - p0 - integral)


def test_plant_is_rigid_step_too():
    """With ``rigid_step`` itself as the plant (as in the simulator) the residual is rounding."""
    r, _, _ = run_locked(ARM, K3, voltages(ARM), N + 1)  # never locked
    assert float(jnp.max(jnp.abs(r))) < 1e-9


def test_external_torque_shows_with_the_observer_time_constant():
    tau_ext = jnp.asarray([2.0, -1.0, 0.5])
    r = np.asarray(run_external(ARM, K3, voltages(ARM), tau_ext))
    tc = int(round(1 / (K_O * DT)))  # samples per time constant
    rel = r / np.asarray(tau_ext) - 1
    # a first-order residual: after 5 time constants it is 1 - e^-5 of the torque (the discrete
    # pole 1 - g, g slightly below K_O dt, makes it 0.75-0.9 %, not 0.67 %)
    assert np.all(np.abs(rel[5 * tc] + np.exp(-5)) < 3e-3)
    # 1e-6 relative needs ln(1e6) ~ 14 of them; after 20 it is ~1e-8, then exact
    assert np.max(np.abs(rel[20 * tc :])) < 1e-6
    assert np.max(np.abs(rel[50 * tc :])) < 1e-12
    assert np.all(np.diff(r[: 5 * tc] * np.sign(np.asarray(tau_ext)), axis=0) > 0)  # monotone (K_O dt <= 1)


def test_blocked_joint_residual_is_the_brake_torque():
    """Joint 2 braked from the start (at rest, so no braking impulse): its residual follows the
    brake's holding torque through the observer's first-order lag. The discrete observer
    leaks a little into the other joints: the model's one-sample prediction under the lagging
    residual moves the joints, and the back-EMF and friction of that motion, coupled through
    ``M^-1``, differ by ``O(dt)`` (measured: 0.52 and 0.075 N m on joints 1 and 3, 0.65 N m of
    the filtered brake torque on joint 2, against a brake torque of +-50 N m)."""
    r, brake, _ = (np.asarray(x) for x in run_locked(ARM, K3, voltages(ARM), 0))
    amplitude = np.max(np.abs(brake[:, 1]))
    assert amplitude > 20.0  # the brake holds the joint's motor
    assert np.all(brake[:, [0, 2]] == 0)
    filtered = first_order(brake, K_O * DT)
    assert np.max(np.abs(r[:, 1] - filtered[:, 1])) < 0.02 * amplitude
    assert np.max(np.abs(r[:, [0, 2]])) < 0.02 * amplitude
    # unfiltered: the lag of a 1st-order filter of 20 ms on a 2 Hz torque, ~25 % of it
    lag = np.max(np.abs(r[100:, 1] - brake[100:, 1]))
    assert 0.1 * amplitude < lag < 0.35 * amplitude


def test_braking_a_moving_joint_is_an_impulse():
    """Braked at 0.5 s while moving: the velocity jump is a momentum jump on every joint, a
    residual impulse ``K_O dp`` that decays with the observer's time constant."""
    lock_at = 500
    r, brake, om = (np.asarray(x) for x in run_locked(ARM, K3, voltages(ARM), lock_at))
    assert abs(om[lock_at - 1, 1]) > 0.1
    assert np.max(np.abs(r[lock_at + 1])) > 10.0  # measured: 60, 38, 6.6 N m
    filtered = first_order(brake, K_O * DT)
    late = slice(lock_at + 200, None)  # 10 time constants later: e^-10 of the impulse
    amplitude = np.max(np.abs(brake[:, 1]))
    assert np.max(np.abs(r[late, 1] - filtered[late, 1])) < 0.02 * amplitude
    assert np.max(np.abs(r[late][:, [0, 2]])) < 0.02 * amplitude


@jax.jit
def quadrature(arm, theta, omega, u, dt):
    """RK4 with 64 steps over ``dt`` of ``(theta, omega, P)`` with ``P' = momentum_rate``: the
    end state and ``P``, the integral of the observer's integrand along the model's solution."""
    fine = 64
    h = dt / fine
    f = lambda a, b: (b, forward_dynamics(arm, a, b, motor_torque(arm, b, u) - friction(arm, b)), momentum_rate(arm, a, b, u))

    def body(c, _):
        x, v, total = c
        k1 = f(x, v)
        k2 = f(x + h / 2 * k1[0], v + h / 2 * k1[1])
        k3 = f(x + h / 2 * k2[0], v + h / 2 * k2[1])
        k4 = f(x + h * k3[0], v + h * k3[1])
        mix = lambda i: (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]) * (h / 6)
        return (x + mix(0), v + mix(1), total + mix(2)), None

    return jax.lax.scan(body, (theta, omega, jnp.zeros(3)), None, length=fine)[0]


def test_momentum_rate_is_the_momentum_derivative():
    """``momentum_rate`` (``C^T omega`` from a jvp of ``M``) is ``d/dt (M omega)`` along the
    fault-free arm, and one observer sample integrates it to the plant's own accuracy.

    Measured (random states moving at 0.3-1 rad/s, 1 ms): the integral of the rate along a fine
    solution equals the momentum change to 3e-15; the observer's sample increment (the model's
    2-sub-step RK4) differs from it by up to 2e-8 N m s (1e-5 where a joint reverses inside the
    sample, across the Coulomb tanh): the plant's own integration error, which the exact-model
    observer shares with the plant, so it never shows in the residual (16 sub-steps: 5e-12)."""
    rng = np.random.default_rng(3)
    fine_arm = rigid_arm(substeps=16)
    for _ in range(3):
        th = jnp.asarray(NOMINAL_THETA + rng.uniform(-0.5, 0.5, 3))
        om = jnp.asarray(rng.choice([-1.0, 1.0], 3) * rng.uniform(0.3, 1.0, 3))  # no reversal in the sample
        u = jnp.asarray(rng.uniform(-2.0, 2.0, 3))
        acc = forward_dynamics(ARM, th, om, motor_torque(ARM, om, u) - friction(ARM, om))
        pdot = jax.jvp(lambda a, b: momentum(ARM, a, b), (th, om), (om, acc))[1]
        np.testing.assert_allclose(momentum_rate(ARM, th, om, u), pdot, rtol=1e-12, atol=1e-12)
        x, v, total = quadrature(ARM, th, om, u, DT)
        np.testing.assert_allclose(momentum(ARM, x, v) - momentum(ARM, th, om), total, rtol=0, atol=1e-13)
        for arm, tol in ((ARM, 1e-7), (fine_arm, 1e-10)):
            settings = MomentumSettings(K3)
            st, r = momentum_update(arm, settings, momentum_init(arm, settings, th, om), th, om, u, DT)
            assert np.all(np.asarray(r) == 0)
            np.testing.assert_allclose(st.integral, total, rtol=0, atol=tol)


TAU = np.asarray((0.05, 0.04, 0.03))
GAIN = np.asarray((1.0, 1.2, 1.5))


@jax.jit
def run_servo(k_o, u, offset, k_block):
    """Servo observer on the ZOH servo plant with an input offset (V) and blocking level k."""
    coeffs = split(servo_zoh(TAU, GAIN, DT))
    settings = MomentumSettings(k_o)

    def step(carry, un):
        x, st = carry
        st, r = servo_momentum_update(TAU, GAIN, settings, st, x[1], un, DT)
        return (plant_step(coeffs, x, un + offset, k_block), st), r

    x0 = (jnp.zeros(3), jnp.zeros(3))
    _, r = jax.lax.scan(step, (x0, servo_momentum_init(TAU, GAIN, settings, x0[1])), u)
    return r


def test_servo_fault_free_is_silent():
    r = run_servo(K3, voltages(ARM), jnp.zeros(3), jnp.zeros(3))
    assert float(jnp.max(jnp.abs(r))) < 1e-9


def test_servo_input_offset_shows_exactly():
    offset = jnp.asarray([0.3, -0.2, 0.1])
    r = np.asarray(run_servo(K3, voltages(ARM), offset, jnp.zeros(3)))
    g = K_O * TAU * -np.expm1(-DT / TAU)  # the exact discrete gain (module docstring)
    n = np.arange(N)[:, None]
    np.testing.assert_allclose(r, np.asarray(offset) * (1 - (1 - g) ** n), rtol=1e-9, atol=1e-12)
    assert np.max(np.abs(r[400:] / np.asarray(offset) - 1)) < 1e-6


def test_servo_blocking_fault_shows():
    """A fully blocked joint (``k = 1``) needs ``-u`` plus the velocity loss to stand still."""
    k = jnp.asarray([0.0, 1.0, 0.0])
    r = np.asarray(run_servo(K3, voltages(ARM), jnp.zeros(3), k))
    assert np.max(np.abs(r[:, [0, 2]])) < 1e-9
    assert np.max(np.abs(r[:, 1])) > 0.3


def test_gradient_wrt_gain_matches_central_differences():
    tau_ext = jnp.asarray([2.0, -1.0, 0.5])
    u = voltages(ARM, 150)

    def loss(k_o):
        r = run_external(ARM, k_o, u, tau_ext)
        return jnp.sum((r - tau_ext[None]) ** 2) * DT

    k0 = jnp.asarray([40.0, 50.0, 60.0])
    grad = np.asarray(jax.grad(loss)(k0))
    eps = 1e-3
    fd = np.asarray([(loss(k0.at[i].add(eps)) - loss(k0.at[i].add(-eps))) / (2 * eps) for i in range(3)])
    assert np.all(np.abs(grad) > 1e-5)  # measured: -1.3e-3, -2.2e-4, -4.2e-5
    np.testing.assert_allclose(grad, fd, rtol=1e-4)


@pytest.mark.parametrize(
    ("k_o", "dt", "match"),
    [
        ([0.0, 50.0, 50.0], DT, r"momentum k_o = 0 .*\(0, inf\) 1/s"),
        ([50.0, -1.0, 50.0], DT, r"momentum k_o = -1 .*index \(1,\)"),
        ([50.0, 50.0, np.nan], DT, "momentum k_o must be finite"),
        ([50.0, 2000.0, 50.0], DT, r"momentum k_o \* dt = 2 .*\(0, 2\)"),
        ([50.0, 50.0, 3000.0], DT, r"k_o \* dt = 3 .*k_o < 2000 1/s"),
        ([50.0, 50.0, 50.0], 0.0, r"dt \(sample time\)"),
    ],
)
def test_gain_checks(k_o, dt, match):
    with pytest.raises(ValueError, match=match):
        momentum_settings(k_o, dt)
    if np.all(np.isfinite(k_o)) and dt > 0:  # the updates check too
        settings = MomentumSettings(jnp.asarray(k_o))
        with pytest.raises(ValueError, match=match):
            momentum_update(ARM, settings, momentum_init(ARM, settings, TH0, OM0), TH0, OM0, jnp.zeros(3), dt)
        with pytest.raises(ValueError, match=match):
            servo_momentum_update(TAU, GAIN, settings, servo_momentum_init(TAU, GAIN, settings, OM0), OM0, jnp.zeros(3), dt)


def test_gain_checks_pass_good_gains_and_traced_ones():
    s = momentum_settings([50.0, 1000.0, 1999.0], DT)
    assert check_momentum(s, DT) is s
    with pytest.raises(ValueError, match=r"shape \(J,\)"):
        momentum_settings(50.0, DT)
    # traced gains pass through unchecked (the checks are for host values)
    r = jax.jit(lambda k: momentum_update(ARM, MomentumSettings(k), momentum_init(ARM, MomentumSettings(k), TH0, OM0), TH0, OM0, jnp.zeros(3), DT)[1])(K3)
    assert r.shape == (3,)
