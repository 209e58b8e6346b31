"""The batched simulator against an independent numpy implementation and closed forms."""

import dataclasses
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.signal
import scipy.stats
from helpers import assert_fields_close
from reference_numpy import scenario_inputs, simulate_numpy

import jaxfdi
from jaxfdi.core.control import PIGains, minimum_jerk, pi_control, quintic_move
from jaxfdi.core.sensors import normals, stream_key
from jaxfdi.sim.loop import Features
from jaxfdi.sim.run import compiled_runner
from jaxfdi.sim.supervisor import Supervisor

ARM = jaxfdi.Arm()
# the reference comparisons use explicit parameters, not the defaults (which may be re-tuned)
PARAMS = jaxfdi.default_params(kp=30.0, ki=150.0, u_max=12.0, k_r=20.0, k_i=200.0, threshold=0.6, hold=5, effort_gain=0.1, effort_pole=0.98)


def reference_run(sc, params, n_steps, record=True):
    s = scenario_inputs(sc)
    p = params
    return simulate_numpy(
        s,
        ARM.lengths,
        p.dt,
        p.controller.kp,
        p.controller.ki,
        p.controller.u_max,
        p.observer.k_r,
        p.observer.k_i,
        p.observer.model.a,
        p.observer.model.b,
        p.detector.threshold,
        int(p.detector.hold),
        n_steps,
        record=record,
        effort_gain=p.detector.effort_gain,
        effort_pole=p.detector.effort_pole,
    )


# --- plant ---------------------------------------------------------------------------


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


# --- kinematics and faults -----------------------------------------------------------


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


def test_fault_matrices_and_blocked_command():
    k = jaxfdi.all_fault_matrices()
    assert k.shape == (8, 3) and len({tuple(r) for r in k}) == 8
    np.testing.assert_array_equal(jaxfdi.fault_code(k), np.arange(8))
    assert [jaxfdi.fault_label(r) for r in k[[0, 1, 6, 7]]] == ["none", "J1", "J2+J3", "J1+J2+J3"]
    theta = np.array([0.3, 0.6, 0.9])
    lock = jaxfdi.Lock(np.array([True, False, True]), np.array([0.1, 0.0, 1.2]))
    np.testing.assert_allclose(jaxfdi.blocked_command(theta, lock), [0.1, 0.6, 1.2])
    kd = np.asarray(jaxfdi.fault_matrix(np.array([1.0, 0.0, 1.0])))
    np.testing.assert_allclose((np.eye(3) - kd) @ theta + kd @ lock.theta0, [0.1, 0.6, 1.2])
    partial = jaxfdi.Lock(np.array([0.25, 0.0, 1.0]), np.array([0.1, 0.0, 1.2]))
    np.testing.assert_allclose(jaxfdi.blocked_command(theta, partial), [0.75 * 0.3 + 0.25 * 0.1, 0.6, 1.2])


# --- controller --------------------------------------------------------------------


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


# --- sensor noise --------------------------------------------------------------------


def test_counter_noise_is_standard_normal_and_independent():
    keys = stream_key(jnp.arange(400, dtype=jnp.uint32))
    steps = jnp.arange(500)
    z = np.asarray(jax.vmap(lambda k: jax.vmap(lambda n: normals(k, n, 0, 3, jnp.float64))(steps))(keys))  # (400, 500, 3)
    flat = z.reshape(-1)
    assert abs(flat.mean()) < 0.01 and abs(flat.std() - 1) < 0.01
    assert abs(scipy.stats.kurtosis(flat, fisher=False) - 3) < 0.05
    assert scipy.stats.kstest(flat, "norm").pvalue > 1e-3
    assert abs(np.corrcoef(z[..., 0].ravel(), z[..., 1].ravel())[0, 1]) < 0.01
    assert abs(np.corrcoef(z[:, :-1, 0].ravel(), z[:, 1:, 0].ravel())[0, 1]) < 0.01  # consecutive samples
    assert abs(np.corrcoef(z[:-1, :, 0].ravel(), z[1:, :, 0].ravel())[0, 1]) < 0.01  # neighbouring seeds
    assert np.abs(flat).max() < 6.0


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


# --- simulation against the numpy reference -----------------------------------------


def test_recorded_trajectory_equals_numpy_reference_noise_off():
    sc = jaxfdi.sample_scenarios(24, seed=11, encoder_noise=0.0, gripper_noise=0.0)
    m, tr = jaxfdi.simulate(sc, params=PARAMS, record=True, dtype=jnp.float64, n_steps=1500)
    ref = reference_run(sc, PARAMS, 1500)
    for name in ("setpoint", "theta", "measured", "theta_model", "u", "x_c1"):
        np.testing.assert_allclose(np.asarray(getattr(tr, name)), ref[name], rtol=0, atol=1e-9, err_msg=name)
    np.testing.assert_array_equal(np.where(np.isfinite(m.alarm_time), np.round(np.asarray(m.alarm_time) / 1e-3), 1500), ref["alarm_step"])
    assert np.sum(ref["alarm_step"] < 1500) > 10  # the comparison covers real alarms
    np.testing.assert_allclose(m.final_theta, ref["final_theta"], atol=1e-9)
    for name in ("theta0_hat", "k_hat", "peak_healthy_stat", "signature_peak", "noise_peak", "joint_motion"):
        np.testing.assert_allclose(np.asarray(getattr(m, name)), ref[name], atol=1e-9, err_msg=name)
    np.testing.assert_allclose(np.asarray(m.theta0_true), np.where(sc.fault > 0, ref["theta_block"], np.nan), atol=1e-12)
    np.testing.assert_array_equal(np.asarray(m.excited), ref["excited"])
    np.testing.assert_array_equal(np.asarray(m.undetectable), ref["undetectable"])


def test_recorded_trajectory_equals_numpy_reference_with_noise():
    sc = jaxfdi.sample_scenarios(8, seed=5, encoder_noise=2e-4)
    _, tr = jaxfdi.simulate(sc, params=PARAMS, record=True, dtype=jnp.float64, n_steps=800)
    ref = reference_run(sc, PARAMS, 800)
    noise = np.asarray(tr.measured) - np.asarray(tr.theta)
    assert 1.5e-4 < noise.std() < 2.5e-4
    # the only difference: numpy's cos against the simulator's bounded-range polynomial
    for name in ("measured", "u", "x_c1"):
        np.testing.assert_allclose(np.asarray(getattr(tr, name)), ref[name], rtol=0, atol=1e-7, err_msg=name)


def test_streamed_metrics_equal_recorded_and_are_batch_invariant():
    sc = jaxfdi.sample_scenarios(40, seed=2)
    m1 = jaxfdi.simulate(sc, n_steps=1200, dtype=jnp.float64)
    m1_again = jaxfdi.simulate(sc, n_steps=1200, dtype=jnp.float64)
    assert_fields_close(m1, m1_again, exact=True)  # the same program on the same inputs: bitwise
    # recording adds outputs (another program) and a sub-batch has other shapes: XLA may
    # vectorise differently, so floats agree to rounding and every event exactly
    m2, tr = jaxfdi.simulate(sc, n_steps=1200, record=True, dtype=jnp.float64)
    assert_fields_close(m1, m2)
    perm = np.random.default_rng(0).permutation(40)
    sub = jax.tree_util.tree_map(lambda x: np.asarray(x)[perm[:13]], sc)
    m3 = jaxfdi.simulate(sub, n_steps=1200, dtype=jnp.float64)
    assert_fields_close(m1, m3, rows=perm[:13])
    # as many scenarios as joints: (B,) against (J, B) in the lane layout must still broadcast
    # per scenario (a per-joint (J,) array mixed into (J, B) lanes would not fail here)
    sub3 = jax.tree_util.tree_map(lambda x: np.asarray(x)[perm[13:16]], sc)
    assert_fields_close(m1, jaxfdi.simulate(sub3, n_steps=1200, dtype=jnp.float64), rows=perm[13:16])
    iso = np.asarray(m1.isolation_correct)
    assert iso.sum() > 20 and np.all(np.isfinite(np.asarray(m1.isolation_delay)[iso]))
    assert np.all(np.asarray(m1.isolation_delay)[iso] >= np.asarray(m1.detection_delay)[iso])
    # the recorded alarm signal and statistic agree with the streamed alarm times
    first = np.where(np.asarray(tr.alarm).any(1), np.asarray(tr.alarm).argmax(1) * 1e-3, np.inf)
    np.testing.assert_allclose(first, m1.alarm_time)


def test_float32_close_to_float64():
    sc = jaxfdi.sample_scenarios(64, seed=4)
    m32 = jaxfdi.simulate(sc, n_steps=2500)
    m64 = jaxfdi.simulate(sc, n_steps=2500, dtype=jnp.float64)
    assert np.asarray(m32.final_theta).dtype == np.float32
    np.testing.assert_allclose(m32.final_theta, m64.final_theta, atol=2e-4)
    assert np.mean(np.asarray(m32.detected) == np.asarray(m64.detected)) > 0.97
    both = np.asarray(m32.detected & m64.detected)
    np.testing.assert_allclose(np.asarray(m32.detection_delay)[both], np.asarray(m64.detection_delay)[both], atol=3e-3)


# --- fault semantics on hand-built scenarios -------------------------------------------


def test_healthy_exact_model_gives_zero_residual():
    sc = jaxfdi.make_scenarios([0.1, 0.2, 0.3], [1.2, 1.0, 0.4], move_duration=1.0)
    m, tr = jaxfdi.simulate(sc, n_steps=2000, record=True, dtype=jnp.float64)
    assert np.max(np.abs(np.asarray(tr.x_c1))) < 1e-12
    assert not bool(m.faulty) and not bool(m.false_alarm) and not bool(m.detected)
    assert float(m.final_tip_error) < 1e-3  # the PI servo settles on the goal
    np.testing.assert_allclose(m.final_theta, [1.2, 1.0, 0.4], atol=5e-4)
    np.testing.assert_allclose(tr.gripper, tr.tip)  # gripper noise off


def test_blocked_joint_is_detected_isolated_and_estimated():
    sc = jaxfdi.make_scenarios([0.1, 0.2, 0.3], [1.2, 1.0, 0.4], move_duration=1.0, fault=[0, 1, 0], onset=0.5, encoder_noise=2e-4, seed=3)
    m, tr = jaxfdi.simulate(sc, n_steps=2000, record=True, dtype=jnp.float64)
    theta = np.asarray(tr.theta)
    n_f = 500
    assert np.all(theta[n_f:, 1] == theta[n_f, 1])  # the blocked joint holds theta(t_f)
    assert bool(m.detected) and bool(m.isolation_correct) and not bool(m.false_alarm)
    np.testing.assert_array_equal(m.alarm, [False, True, False])
    assert 0.0 < float(m.detection_delay) < 0.1
    assert float(m.isolation_delay) == float(m.detection_delay)
    np.testing.assert_allclose(float(m.theta0_true[1]), theta[n_f, 1])
    k = int(round(float(m.alarm_time[1]) / 1e-3))
    np.testing.assert_allclose(float(m.theta0_hat[1]), np.asarray(tr.measured)[k - 4 : k + 1, 1].mean(), atol=1e-12)
    assert abs(float(m.theta0_hat[1]) - theta[n_f, 1]) < 4e-4  # mean of 5 readings, sigma 2e-4
    assert abs(float(m.k_hat[1]) - 1) < 0.05 and abs(float(m.k_hat[0])) < 0.05
    # x_c1 tends to -u on the blocked joint (eq. 9)
    tail = slice(1500, 2000)
    np.testing.assert_allclose(np.asarray(tr.x_c1)[tail, 1], -np.asarray(tr.u)[tail, 1], rtol=0.02)


def test_fault_while_settling_is_revealed_by_the_integrator_and_never_onset_is_healthy():
    # J1 blocks 0.5 s after its move, still 1.5 mrad short of the set point: the PI integrator
    # winds the command up against the stop, x_c1 follows (-u), and the fault is found late
    sc = jaxfdi.make_scenarios([0.1, 0.2, 0.3], [1.2, 1.0, 0.4], move_duration=1.0, fault=[[1, 0, 0], [1, 0, 0]], onset=[1.5, np.inf])
    m = jaxfdi.simulate(sc, params=jaxfdi.default_params(threshold=0.13, effort_gain=0.15), n_steps=2500, dtype=jnp.float64)
    assert bool(m.faulty[0]) and bool(m.excited[0, 0]) and bool(m.detected[0]) and not bool(m.missed[0])
    assert float(m.detection_delay[0]) > 0.3
    assert not bool(m.faulty[1]) and not bool(m.false_alarm[1])


def test_partial_fault_slows_the_joint():
    sc = jaxfdi.make_scenarios([0.1, 0.1, 0.1], [1.0, 1.0, 1.0], move_duration=1.0, fault=[[0, 0, 0], [0.5, 0, 0]], onset=0.3)
    _, tr = jaxfdi.simulate(sc, n_steps=1000, record=True, dtype=jnp.float64)
    v_healthy = np.diff(np.asarray(tr.theta)[0, 300:320, 0])
    v_partial = np.diff(np.asarray(tr.theta)[1, 300:320, 0])
    assert np.all(v_partial < v_healthy)


def test_false_alarm_before_onset_is_counted():
    params = jaxfdi.default_params(threshold=0.01)  # far too low for 5 % mismatch
    sc = jaxfdi.sample_scenarios(16, seed=1)
    m = jaxfdi.simulate(sc, params=params, n_steps=1500)
    assert np.all(np.asarray(m.false_alarm)[np.asarray(jaxfdi.fault_code(sc.fault)) == 0])
    assert np.mean(np.asarray(m.false_alarm)) > 0.5


# --- compilation and memory ----------------------------------------------------------------


def test_the_scan_keeps_scenarios_in_the_vector_lanes():
    """The compiled loop of the default program carries every per-joint array as (J, B), the
    scenario axis minor (jaxfdi.sim.lanes), and moves no data between layouts inside it."""
    sc = jaxfdi.sample_scenarios(8, seed=0, encoder_noise=0.0, gripper_noise=0.0)
    params = jaxfdi.default_params()
    fn = compiled_runner(tuple(jax.local_devices()[:1]), 50, False, False, Features(noise=False))
    sc = dataclasses.replace(sc, seed=np.asarray(sc.seed).astype(np.uint32))
    text = fn.lower(ARM, params, jax.tree_util.tree_map(jnp.asarray, sc), Supervisor()).compile().as_text()
    loop = next(line for line in text.splitlines() if " while(" in line)
    assert "[3,8]" in loop and "[8,3]" not in loop
    name = re.search(r"body=%([\w.\-]+)", loop).group(1)
    body = text[text.index(f"\n%{name} ") :]
    assert "transpose" not in body[: body.index("\n}\n")]


def test_changing_numbers_does_not_recompile():
    sc = jaxfdi.sample_scenarios(8, seed=0)
    jaxfdi.simulate(sc, n_steps=300)
    fn = compiled_runner(tuple(jax.local_devices()), 300, False, False, Features(noise=True))
    size = fn._cache_size()
    jaxfdi.simulate(jaxfdi.sample_scenarios(8, seed=9, mismatch=0.1), params=jaxfdi.default_params(k_r=35.0, threshold=0.4, hold=9), n_steps=300)
    assert fn._cache_size() == size >= 1  # other tests may have compiled other plants at this horizon


def test_streamed_memory_does_not_grow_with_horizon():
    sc = jaxfdi.sample_scenarios(64, seed=0)
    args = (jaxfdi.Arm(), PARAMS, dataclasses.replace(sc, seed=np.asarray(sc.seed, np.uint32)), Supervisor())
    devices = tuple(jax.local_devices())
    temps = [compiled_runner(devices, n, False, False, Features(noise=True)).lower(*args).compile().memory_analysis().temp_size_in_bytes for n in (100, 20000)]
    assert temps[0] == temps[1]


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


def test_bad_lock():
    with pytest.raises(ValueError, match="lock.mask"):
        jaxfdi.Lock(np.array([0.0, 1.5, 0.0]), np.zeros(3))
    with pytest.raises(ValueError, match="blocking position"):
        jaxfdi.validate_lock(ARM, jaxfdi.Lock.from_joints({2: 2.0}))
    with pytest.raises(ValueError, match="lock joint"):
        jaxfdi.Lock.from_joints({4: 0.0})


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(fault=np.array([0.0, 1.2, 0.0])), "scenario.fault"),
        (dict(fault=np.array([0.0, np.nan, 0.0])), "scenario.fault"),
        (dict(theta_start=np.array([0.1, 2.0, 0.1])), "theta_start: joint 2"),
        (dict(theta_goal=np.array([-0.5, 0.2, 0.1])), "theta_goal: joint 1"),
        (dict(move_duration=np.array(0.0)), "move_duration"),
        (dict(onset=np.array(np.nan)), "onset"),
        (dict(encoder_noise=np.array(-1.0)), "encoder_noise"),
    ],
)
def test_bad_scenario_fields(change, match):
    sc = dataclasses.replace(jaxfdi.make_scenarios([0.1, 0.2, 0.3], [0.5, 0.6, 0.7]), **change)
    with pytest.raises(ValueError, match=match):
        jaxfdi.simulate(sc, n_steps=10)


def test_bad_horizon_dt_shapes_dtype():
    sc = jaxfdi.make_scenarios([0.1, 0.2, 0.3], [0.5, 0.6, 0.7])
    for n in (0, -5, 2.5):
        with pytest.raises(ValueError, match="n_steps"):
            jaxfdi.simulate(sc, n_steps=n)
    with pytest.raises(ValueError, match="dt"):
        jaxfdi.default_params(dt=0.0)
    with pytest.raises(ValueError, match="dt"):
        jaxfdi.simulate(sc, params=dataclasses.replace(PARAMS, dt=np.float64(-1e-3)), n_steps=10)
    batch = jaxfdi.make_scenarios(np.full((4, 3), 0.2), np.full((4, 3), 0.5))
    with pytest.raises(ValueError, match="fault has shape"):
        jaxfdi.simulate(dataclasses.replace(batch, fault=np.zeros((3, 3))), n_steps=10)
    with pytest.raises(ValueError, match="broadcast"):
        jaxfdi.make_scenarios(np.full((4, 3), 0.2), np.full((5, 3), 0.5))
    with pytest.raises(ValueError, match="dtype"):
        jaxfdi.simulate(sc, n_steps=10, dtype=jnp.int32)
    with pytest.raises(ValueError, match="hold"):
        jaxfdi.default_params(hold=0)


# --- adaptive threshold and excitation ---------------------------------------------------------


def fast_fault_free(n, seed):
    """Fault-free runs whose moves are as fast as the supervisor's re-plans (5 % mismatch, noise)."""
    return jaxfdi.sample_scenarios(n, seed=seed, faults=np.zeros((1, 3)), duration_range=(0.3, 0.4), encoder_noise=2e-4)


def test_adaptive_threshold_follows_the_commanded_motion():
    free = fast_fault_free(64, 21)
    blocked = jaxfdi.sample_scenarios(64, seed=22, faults=[[1, 0, 0], [0, 1, 0], [0, 0, 1]], encoder_noise=2e-4)
    common = dict(k_r=(237.4, 199.4, 161.0), k_i=(1366.4, 1159.8, 945.3), threshold=(0.13, 0.11, 0.09))
    fixed = jaxfdi.default_params(effort_gain=0.0, **common)
    adaptive = jaxfdi.default_params(effort_gain=0.15, **common)
    # with h at the noise floor, fast moves of a mismatched plant cross a fixed threshold ...
    assert np.mean(np.asarray(jaxfdi.simulate(free, params=fixed, n_steps=1500).false_alarm)) > 0.3
    # ... but not h + a e: x_c1 of a healthy joint is about (dK/K - dtau/tau) u
    assert not np.any(np.asarray(jaxfdi.simulate(free, params=adaptive, n_steps=1500).false_alarm))
    m = jaxfdi.simulate(blocked, params=adaptive, n_steps=3000)
    assert np.all(np.asarray(m.isolation_correct)) and np.nanmax(np.asarray(m.isolation_delay)) < 0.03


def test_undetectable_flag_predicts_detection():
    # onsets from mid-move to well after the move: faults at rest with little or no command
    base = jaxfdi.sample_scenarios(448, seed=23, faults=jaxfdi.all_fault_matrices(3)[1:], encoder_noise=2e-4)
    onset = np.asarray(base.move_start) + np.asarray(base.move_duration) * np.random.default_rng(3).uniform(0.3, 1.8, 448)
    sc = dataclasses.replace(base, onset=onset)
    params = jaxfdi.default_params(k_r=(237.4, 199.4, 161.0), k_i=(1366.4, 1159.8, 945.3), threshold=(0.13, 0.11, 0.09), effort_gain=0.15)
    m = jax.device_get(jaxfdi.simulate(sc, params=params, n_steps=3000))
    fault = np.asarray(sc.fault) > 0
    und, marg, det = np.asarray(m.undetectable), np.asarray(m.marginal), np.asarray(m.detected)
    excited = np.asarray(m.excited).any(1)
    assert und.sum() >= 5 and excited.sum() >= 200  # both kinds are present
    np.testing.assert_array_equal(und | marg | excited, np.asarray(m.faulty))  # every faulty run is one of three
    assert not np.any(und & marg) and not np.any(und & excited) and not np.any(marg & excited)
    # undetectable: no faulty joint can alarm (the noise-free twin plus the largest noise stays below h)
    assert not np.any(np.asarray(m.alarm)[und] & fault[und])
    # excited: the detector finds at least 99 % of them
    assert np.mean(det[excited]) >= 0.99
    # a joint blocked after the move and never commanded again is undetectable
    rest = jaxfdi.make_scenarios([0.1, 0.2, 0.3], [1.2, 1.0, 0.4], move_duration=1.0, fault=[0, 1, 0], onset=2.0)
    r = jaxfdi.simulate(rest, params=params, n_steps=3000, dtype=jnp.float64)
    assert bool(r.undetectable) and not bool(r.detected) and not bool(r.missed)


def test_import_has_no_side_effects_and_configure_cpu_sets_the_flags():
    import json
    import os
    import subprocess
    import sys

    code = (
        "import os, sys, json; import jaxfdi, jaxfdi.viz, jaxfdi.tuning, jaxfdi.sweep\n"
        "before = dict(flags=os.environ.get('XLA_FLAGS'), pyplot='matplotlib.pyplot' in sys.modules)\n"
        "applied = jaxfdi.configure_cpu(2)\n"
        "import jax; n = len(jax.devices())\n"
        "print(json.dumps(dict(before=before, applied=applied, after=os.environ.get('XLA_FLAGS'), devices=n)))\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAXFDI_KEEP_XLA_FLAGS")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env | {"JAX_PLATFORMS": "cpu"}, timeout=120)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["before"] == {"flags": None, "pyplot": False}  # importing changes nothing
    assert r["applied"] and r["devices"] == 2
    assert "--xla_cpu_multi_thread_eigen=false" in r["after"] and "--xla_cpu_use_fusion_emitters=false" in r["after"]


def test_scan_options_come_from_the_layout(monkeypatch):
    from jaxfdi.fusion import LEAN, SIMULATOR
    from jaxfdi.sim.devices import scan_options

    cpu = jax.local_devices()[:1]
    monkeypatch.delenv("JAXFDI_KEEP_XLA_FLAGS", raising=False)
    assert scan_options(cpu, SIMULATOR) == {"xla_cpu_use_fusion_emitters": True}
    assert scan_options(cpu, LEAN) == {"xla_cpu_use_fusion_emitters": False}
    monkeypatch.setenv("JAXFDI_KEEP_XLA_FLAGS", "1")
    assert scan_options(cpu, LEAN) == {}


def test_program_without_noise_equals_the_noisy_program_at_zero_noise():
    # simulate compiles a program that draws no noise when the batch has none; it must give
    # the numbers of the general program fed zero noise, and so must the program with every
    # feature on (extended fault model, sensor faults, the sticking estimate) fed neutral
    # settings. They are other programs, which XLA may fuse and contract differently (the
    # fusion emitters do: 1 ulp in a signature peak): equal to float64 rounding.
    sc = jaxfdi.sample_scenarios(16, seed=4, encoder_noise=0.0, gripper_noise=0.0)
    fast, traj = jaxfdi.simulate(sc, params=PARAMS, n_steps=1500, record=True, dtype=jnp.float64, supervisor=True)
    devices = tuple(jax.local_devices())
    args = (jaxfdi.Arm(), PARAMS, dataclasses.replace(sc, seed=np.asarray(sc.seed, np.uint32)), Supervisor())
    assert np.any(np.isfinite(np.asarray(fast.alarm_time)))  # alarms fired: the comparison sees them
    for features, rtol in ((Features(noise=True), 1e-13), (Features(noise=True, timing=True, sensors=True, partial=True), 1e-13)):
        ref, signals = compiled_runner(devices, 1500, True, True, features)(*jaxfdi.sim.cast_floats(args, jnp.float64))
        ref = jaxfdi.with_optimal_error(ref, sc)
        for name in ("alarm_time", "final_theta", "k_hat", "signature_peak", "noise_peak", "theta0_hat", "joint_motion", "final_tip_error", "diagnosis"):
            np.testing.assert_allclose(np.asarray(getattr(fast, name)), np.asarray(getattr(ref, name)), rtol=rtol, atol=100 * rtol, err_msg=name)
        for name in ("measured", "x_c1", "gripper"):
            np.testing.assert_allclose(np.asarray(getattr(traj, name)), np.asarray(signals[name]), rtol=rtol, atol=100 * rtol, err_msg=name)


def test_simulate_uses_every_core_without_being_asked():
    import json
    import os
    import subprocess
    import sys

    code = (
        "import json, jaxfdi, jax, numpy as np\n"
        "m = jaxfdi.simulate(jaxfdi.sample_scenarios(6, seed=0), n_steps=1500)\n"
        "print(json.dumps(dict(devices=len(jax.devices()), signature=np.asarray(m.signature_peak).tolist(), alarm=np.asarray(m.alarm_time).tolist())))\n"
    )
    # the script runs as a user's does: default flags
    drop = ("XLA_FLAGS", "JAXFDI_KEEP_XLA_FLAGS", "JAXFDI_CPU")
    env = {k: v for k, v in os.environ.items() if k not in drop} | {"JAX_PLATFORMS": "cpu"}
    cores = len(os.sched_getaffinity(0))
    # float32 as a script runs it, here on one device
    here = jaxfdi.simulate(jaxfdi.sample_scenarios(6, seed=0), n_steps=1500)
    for extra, expected in (({}, cores), ({"JAXFDI_CPU": "keep"}, 1), ({"XLA_FLAGS": "--xla_force_host_platform_device_count=3"}, 3)):
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env | extra, timeout=120)
        assert out.returncode == 0, out.stderr
        got = json.loads(out.stdout.strip().splitlines()[-1])
        assert got["devices"] == expected, extra
        # other device counts: the same alarms, the same signature peaks to float32 rounding
        np.testing.assert_array_equal(got["alarm"], np.asarray(here.alarm_time))
        np.testing.assert_allclose(got["signature"], np.asarray(here.signature_peak), rtol=1e-4, atol=1e-5)
