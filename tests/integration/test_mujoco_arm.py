"""MuJoCo as an independent simulator of the arm (``experiments/mujoco_arm.py``): its model of a
``RigidArm`` has jaxfdi's mass matrix, motors and trajectories; its closed-loop recordings carry
jaxfdi's PI commands and a brake that holds; ``jaxfdi.identify.fit_rigid`` predicts held-out
MuJoCo torques within 2 %; ``jaxfdi.data.replay`` with the torque residual, its thresholds
calibrated on fault-free MuJoCo recordings, isolates each blocked joint."""

import dataclasses
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("mujoco")
import mujoco  # noqa: E402

import jaxfdi  # noqa: E402
from jaxfdi import data, identify  # noqa: E402
from jaxfdi.core.control import pi_control, quintic_coefficients, quintic_eval  # noqa: E402
from jaxfdi.dynamics import mass_matrix, motor_torque, rigid_step  # noqa: E402
from jaxfdi.sim import initial_plan, setpoint  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "experiments"))
import mujoco_arm  # noqa: E402

TRUE = mujoco_arm.true_arm()
EPS = np.finfo(np.float64).eps
MOVES = dict(plant="rigid", mismatch=0.0, min_move=0.3, duration_range=(1.0, 1.6))
N_STEPS = 2000


@jax.jit
def jaxfdi_open_loop(rigid, theta0, omega0, u):
    """jaxfdi's plant step (two RK4 sub-steps of 0.5 ms per 1 ms sample) under voltages u (N, 3)."""

    def body(state, u_n):
        state = rigid_step(rigid, state[0], state[1], u_n, mujoco_arm.DT, substeps=mujoco_arm.SUBSTEPS)
        return state, state

    _, (theta, omega) = jax.lax.scan(body, (theta0, omega0), u)
    return jnp.concatenate([theta0[None], theta]), jnp.concatenate([omega0[None], omega])


def voltages(n: int) -> np.ndarray:
    t = np.arange(n) * mujoco_arm.DT
    return np.stack([2.0 + 0.5 * np.sin(3 * t), 2.5 - 0.8 * np.cos(5 * t), 1.5 + 1.2 * np.sin(7 * t + 0.3)], -1)


def test_mujocos_mass_matrix_is_jaxfdis():
    model = mujoco_arm.build(TRUE)
    for theta in np.random.default_rng(0).uniform(-np.pi, np.pi, (8, 3)):
        np.testing.assert_allclose(mujoco_arm.mass_matrix(model, theta), mass_matrix(TRUE, jnp.asarray(theta)), rtol=0, atol=1e-10)


def test_mujocos_actuators_are_jaxfdis_motors():
    model = mujoco_arm.build(TRUE)
    d = mujoco.MjData(model)
    d.qpos[:], d.qvel[:], d.ctrl[:] = (0.3, 0.5, -0.2), (1.3, -0.7, 2.1), (4.0, -3.0, 7.5)
    mujoco.mj_forward(model, d)
    want = np.asarray(motor_torque(TRUE, jnp.asarray(d.qvel), jnp.asarray(d.ctrl)))
    np.testing.assert_allclose(d.actuator_force, want, rtol=1e-14, atol=0)


def test_open_loop_voltages_give_jaxfdis_trajectory_without_coulomb_friction():
    """The same voltages from the same state: the same angles to 1e-10 rad over 1 s. Both
    integrate the same ODE with the classical RK4 at h = 0.5 ms, so only the order of the
    floating-point operations differs (it measured 1e-16 rad); a model difference shows up far
    above the tolerance: an inertia 1e-4 off moves the trajectory by more than 100 times it."""
    frictionless = dataclasses.replace(TRUE, coulomb=np.zeros(3))
    theta0, omega0 = np.array([0.3, 0.7, -0.4]), np.array([0.5, -0.3, 0.2])
    u = voltages(1000) - 2.0  # reversing motion: the velocities cross zero
    got, _ = mujoco_arm.open_loop(mujoco_arm.build(frictionless), theta0, omega0, u)
    want, _ = jaxfdi_open_loop(frictionless, jnp.asarray(theta0), jnp.asarray(omega0), jnp.asarray(u))
    assert np.ptp(got, 0).min() > 0.05  # every joint moves
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-10)
    other = dataclasses.replace(frictionless, inertia=np.asarray(frictionless.inertia) * (1 + 1e-4))
    off, _ = mujoco_arm.open_loop(mujoco_arm.build(other), theta0, omega0, u)
    assert np.abs(off - want).max() > 1e-8


def test_open_loop_voltages_give_jaxfdis_trajectory_with_coulomb_friction_during_motion():
    """With Coulomb friction, while every joint moves faster than 0.2 rad/s (20 Coulomb widths:
    jaxfdi's tanh is 1 to 1e-17, MuJoCo's frictionloss slides at its full force): 1e-10 rad."""
    theta0, omega0 = np.array([0.3, 0.7, -0.4]), np.array([2.0, 2.0, 2.0])
    u = voltages(300)
    got, omega = mujoco_arm.open_loop(mujoco_arm.build(TRUE), theta0, omega0, u)
    want, _ = jaxfdi_open_loop(TRUE, jnp.asarray(theta0), jnp.asarray(omega0), jnp.asarray(u))
    assert np.abs(omega).min() > 0.2
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-10)


def test_the_recorders_control_laws_are_jaxfdis():
    rng = np.random.default_rng(1)
    gains = jaxfdi.default_params().controller
    error, integral = rng.normal(0, 0.5, (64, 3)), rng.normal(0, 0.05, (64, 3))  # many saturate at 12 V
    u, z = mujoco_arm.pi_step(gains, error, integral, 1e-3)
    u_ref, z_ref = jax.vmap(lambda e, i: pi_control(gains, e, i, 1e-3))(jnp.asarray(error), jnp.asarray(integral))
    assert np.any(np.abs(u) == 12.0) and np.any(np.abs(u) < 12.0)
    np.testing.assert_allclose(u, u_ref, rtol=4 * EPS, atol=0)
    np.testing.assert_array_equal(z, z_ref)
    start, goal = rng.uniform(0, 1.5, (64, 3)), rng.uniform(0, 1.5, (64, 3))
    t0, duration = rng.uniform(0, 0.2, 64), rng.uniform(0.5, 2.0, 64)
    coeffs = quintic_coefficients(jnp.asarray(start), jnp.zeros((64, 3)), jnp.zeros((64, 3)), jnp.asarray(goal), jnp.asarray(duration))
    for t in (0.0, 0.15, 0.6, 1.1, 2.5):
        want = quintic_eval(coeffs, jnp.asarray(t0), jnp.asarray(duration), t)
        np.testing.assert_allclose(mujoco_arm.quintic_setpoints(start, goal, t0, duration, t), want, rtol=0, atol=8 * EPS)


@pytest.fixture(scope="module")
def blocked():
    """One recording per joint blocked at its onset, without noise, and its scenarios."""
    sc = jaxfdi.sample_scenarios(3, seed=41, faults=np.eye(3), encoder_noise=0.0, gripper_noise=0.0, **MOVES)
    return sc, mujoco_arm.record(TRUE, sc, N_STEPS, source="blocked")


@jax.jit
def jaxfdi_commands(gains, scenario, y):
    """jaxfdi's PI commands (N, 3) V on the readings ``y (N, 3)`` of one scenario's move, as the
    simulator computes them (``jaxfdi.sim.loop``: set point of the plan, then ``pi_control``)."""
    plan = initial_plan(scenario)

    def body(z, inputs):
        n, y_n = inputs
        u, z = pi_control(gains, setpoint(plan, n * mujoco_arm.DT) - y_n, z, mujoco_arm.DT)
        return z, u

    return jax.lax.scan(body, jnp.zeros(3, y.dtype), (jnp.arange(y.shape[0]), y))[1]


def test_recorded_commands_are_jaxfdis_pi_on_the_readings_and_the_brake_holds(blocked):
    sc, recs = blocked
    gains = jaxfdi.default_params().controller
    for b, rec in enumerate(recs):
        row = jax.tree_util.tree_map(lambda x, b=b: jnp.asarray(np.asarray(x)[b]), sc)
        np.testing.assert_allclose(rec.u, jaxfdi_commands(gains, row, jnp.asarray(rec.y)), rtol=0, atol=1e-12)
        # the blocked joint is labelled from its onset sample and stays at its angle there
        j = b
        onset = int(np.ceil(float(np.asarray(sc.onset)[b]) / mujoco_arm.DT - 1e-9))
        np.testing.assert_array_equal(rec.fault[:, j], np.arange(N_STEPS) >= onset)
        assert not rec.fault[:, np.arange(3) != j].any()
        held = rec.y[onset:, j] - rec.y[onset, j]
        speed = abs(rec.y[onset, j] - rec.y[onset - 1, j]) / mujoco_arm.DT
        assert speed > 0.1  # blocked while moving
        assert np.abs(held).max() < 1e-3 * max(speed, 1.0)  # the brake's overshoot, 0.4 ms times the speed
        assert np.abs(held[20:]).max() < 1e-5  # held after 20 ms, against the PI's growing push
        assert np.abs(rec.u[-1, j]) > 5.0  # the PI's integral winds up against the brake (a k_u of 5 V: > 40 N m)
        # the other joints reached their goals
        free = np.arange(3) != j
        np.testing.assert_allclose(rec.y[-1, free], np.asarray(sc.theta_goal)[b, free], atol=5e-3)


def test_unsupported_faults_are_refused():
    sc = jaxfdi.make_scenarios(theta_start=[[0.2, 0.3, 0.4]], theta_goal=[[1.0, 1.1, 1.2]], fault=[[0.5, 0.0, 0.0]], onset=0.3)
    with pytest.raises(ValueError, match="scenarios.fault"):
        mujoco_arm.record(TRUE, sc, 10)
    sc = jaxfdi.make_scenarios(
        theta_start=[[0.2, 0.3, 0.4]], theta_goal=[[1.0, 1.1, 1.2]], encoder_drift=[[0.1, 0.0, 0.0]], encoder_onset=[[0.3, np.inf, np.inf]]
    )
    with pytest.raises(ValueError, match="sensor.drift"):
        mujoco_arm.record(TRUE, sc, 10)
    with pytest.raises(ValueError, match="batch of 3-joint runs"):
        mujoco_arm.record(TRUE, jaxfdi.make_scenarios(theta_start=[0.2, 0.3, 0.4], theta_goal=[1.0, 1.1, 1.2]), 10)


def test_fit_rigid_predicts_held_out_mujoco_torques_within_two_percent():
    """Ten fault-free closed-loop recordings of 2.5 s, the last three held out. MuJoCo's hard
    Coulomb friction (stiction at rest, a sharp switch at reversals) is not the model's tanh: the
    true arm itself predicts single recordings to 0.5-1.9 % (joints 2, 3 the worst)."""
    sc = jaxfdi.sample_scenarios(10, seed=5, faults=[[0, 0, 0]], **MOVES)
    recs = mujoco_arm.record(TRUE, sc, 2500, source="train")
    fit = identify.fit_rigid(recs, signal="tau", validation=[7, 8, 9])
    assert fit.signal == "tau" and fit.validation == ("train[7]", "train[8]", "train[9]")
    assert np.all(fit.validation_error < 0.02), fit.validation_error
    assert fit.base.rank == 14 and len(fit.base.names) == 18
    assert fit.base.unidentifiable[:2] == ("armature1: only in Izz1 + 1 armature1", "m1: no effect")
    assert [u.split(":")[0] for u in fit.base.unidentifiable] == ["armature1", "m1", "m2", "m3"]
    # the gravity moments come out near the truth's (the nominal arm is 5-25 % off)
    truth = dict(zip(fit.base.base, fit.base.of(identify.standard_parameters(TRUE))))
    got = dict(zip(fit.base.base, fit.base.values))
    for name in ("mc1 + 1 m2 + 1 m3", "mc2 + 0.8 m3", "mc3"):
        assert abs(got[name] / truth[name] - 1) < 0.01, (name, got[name], truth[name])


def test_replay_with_calibrated_thresholds_isolates_each_blocked_joint():
    """The torque residual on its nominal model (``default_params(generator="torque")``, 5-25 %
    off MuJoCo's arm), thresholds calibrated on eight fault-free recordings: each blocked joint
    alone in alarm within 50 ms of its onset, nothing before it."""
    params = jaxfdi.default_params(generator="torque")
    free = mujoco_arm.record(TRUE, jaxfdi.sample_scenarios(8, seed=6, faults=[[0, 0, 0]], **MOVES), N_STEPS, source="free")
    calibrated = data.calibrate_on_recordings(free, params, dtype=jnp.float64)
    assert np.all(np.asarray(calibrated.detector.threshold) != np.asarray(params.detector.threshold))
    sc = jaxfdi.sample_scenarios(3, seed=42, faults=np.eye(3), **MOVES)
    recs = mujoco_arm.record(TRUE, sc, N_STEPS, source="blocked")
    out = data.replay(recs, calibrated, dtype=jnp.float64)
    onset = np.ceil(np.asarray(sc.onset) / mujoco_arm.DT - 1e-9) * mujoco_arm.DT
    np.testing.assert_array_equal(out.isolated, np.eye(3, dtype=bool))
    delay = np.asarray(out.alarm_time)[np.arange(3), np.arange(3)] - onset
    assert np.all((delay >= 0) & (delay <= 0.05)), delay
