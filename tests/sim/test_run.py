"""``jaxfdi.simulate`` (``jaxfdi.sim.run``) against an independent numpy implementation and closed
forms: recorded and streamed runs, dtypes, fault semantics on hand-built scenarios, compilation
and memory, and the validation of its inputs."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_fields_close
from reference_numpy import scenario_inputs, simulate_numpy

import jaxfdi
from jaxfdi.sim.devices import scan_options
from jaxfdi.sim.loop import Features
from jaxfdi.sim.run import compiled_runner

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


def test_changing_numbers_does_not_recompile():
    sc = jaxfdi.sample_scenarios(8, seed=0)
    jaxfdi.simulate(sc, n_steps=300)
    devices = tuple(jax.local_devices())
    layout = jaxfdi.fusion.SIMULATOR  # simulate's default: the program of the call above
    fn = compiled_runner(devices, 300, False, Features(noise=True, layout=layout), tuple(sorted(scan_options(devices, layout).items())))
    size = fn.jitted._cache_size()
    jaxfdi.simulate(jaxfdi.sample_scenarios(8, seed=9, mismatch=0.1), params=jaxfdi.default_params(k_r=35.0, threshold=0.4, hold=9), n_steps=300)
    assert fn.jitted._cache_size() == size >= 1  # other tests may have compiled other plants at this horizon


def test_streamed_memory_does_not_grow_with_horizon():
    sc = jaxfdi.sample_scenarios(64, seed=0)
    args = (jaxfdi.Arm(), PARAMS, dataclasses.replace(sc, seed=np.asarray(sc.seed, np.uint32)))
    devices = tuple(jax.local_devices())
    temps = [compiled_runner(devices, n, False, Features(noise=True)).lower(*args).compile().memory_analysis().temp_size_in_bytes for n in (100, 20000)]
    assert temps[0] == temps[1]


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


def test_simulate_refuses_a_tampered_scenario():
    sc = jaxfdi.make_scenarios([0.3, 0.4, 0.5], [1.0, 1.1, 1.2], onset=0.5)
    bad = dataclasses.replace(sc, sensor=dataclasses.replace(sc.sensor, bias=np.array([0.0, np.nan, 0.0])))
    with pytest.raises(ValueError, match="sensor.bias"):
        jaxfdi.simulate(bad, n_steps=10)
