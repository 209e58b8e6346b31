"""Paper section 5: the fuller fault model (per-joint starts, clearing, incipient ramps, the two
readings of a partial fault, sensor faults), the gripper position in the FDI structure (fig. 6)
and the diagnosis logic, against a plain-numpy reference and the structural facts."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from reference_numpy import scenario_inputs, simulate_numpy

import jaxfdi
from jaxfdi.core.diagnosis import class_names, code_of, diagnose, gripper_init

ARM = jaxfdi.Arm()
PARAMS = jaxfdi.default_params(kp=30.0, ki=150.0, u_max=12.0, k_r=20.0, k_i=200.0, threshold=0.6, hold=5, effort_gain=0.1, effort_pole=0.98)
ALL = ("theta1", "theta2", "theta3", "gripper")
NAMES = class_names(3)


def reference(sc, params, n_steps):
    s = scenario_inputs(sc, extended=True)
    p = params
    args = (p.dt, p.controller.kp, p.controller.ki, p.controller.u_max, p.observer.k_r, p.observer.k_i, p.observer.model.a, p.observer.model.b)
    return simulate_numpy(
        s, ARM.lengths, *args, p.detector.threshold, int(p.detector.hold), n_steps, effort_gain=p.detector.effort_gain, effort_pole=p.detector.effort_pole
    )


def fault_kinds_batch():
    """One scenario per new fault kind, noise-free; the same move for all."""
    start, goal = [0.3, 0.4, 0.5], [1.2, 1.1, 1.3]
    inf = np.inf
    rows = [
        dict(fault=[1, 0, 1], stagger=[0, 0, 0.3]),  # staggered blocks
        dict(fault=[0, 1, 0], clear=[inf, 0.9, inf]),  # a jam that clears
        dict(fault=[0.6, 0, 0], ramp=[0.4, 0, 0]),  # incipient, sticking
        dict(fault=[0, 0.5, 0], partial="mix"),  # eq. 10 mix
        dict(encoder_bias=[0.03, 0, 0], encoder_onset=[0.7, inf, inf]),
        dict(encoder_stuck=[False, True, False], encoder_onset=[inf, 0.6, inf]),
        dict(encoder_drift=[0, 0, 0.2], encoder_onset=[inf, inf, 0.5]),
    ]
    one = lambda sc: jax.tree_util.tree_map(lambda x: np.asarray(x)[None], sc)  # noqa: E731 (a batch of one)
    return [one(jaxfdi.make_scenarios(start, goal, move_start=0.1, move_duration=1.5, onset=0.5, **r)) for r in rows]


@pytest.fixture(scope="module")
def kinds():
    scs = fault_kinds_batch()
    out = []
    for sc in scs:
        m, tr = jaxfdi.simulate(sc, params=PARAMS, n_steps=1500, record=True, dtype=jnp.float64)
        out.append((sc, m, tr, reference(jaxfdi.sim.cast_floats(sc, jnp.float64), PARAMS, 1500)))
    return out


def test_each_fault_kind_equals_the_numpy_reference(kinds):
    for i, (_, m, tr, ref) in enumerate(kinds):
        for name in ("theta", "measured", "x_c1"):
            np.testing.assert_allclose(np.asarray(getattr(tr, name)), ref[name], rtol=0, atol=1e-9, err_msg=f"row {i} {name}")
        alarm = np.where(np.isfinite(m.alarm_time), np.round(np.asarray(m.alarm_time) / 1e-3), 1500)
        np.testing.assert_array_equal(alarm, ref["alarm_step"], err_msg=f"row {i}")
        np.testing.assert_allclose(np.asarray(m.final_theta), ref["final_theta"], atol=1e-9)
        np.testing.assert_allclose(np.asarray(m.k_hat), ref["k_hat"], rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(np.asarray(m.excited), ref["excited"], err_msg=f"row {i}")
    # the cases did what they say: a staggered joint blocks later, a cleared jam moves again,
    # a stuck encoder holds its reading while the joint moves
    theta = [np.asarray(k[2].theta)[0] for k in kinds]
    assert np.ptp(theta[0][500:800, 2]) > 0.05 and np.ptp(theta[0][800:, 2]) == 0.0 and np.ptp(theta[0][500:, 0]) == 0.0
    assert np.ptp(theta[1][500:900, 1]) == 0.0 and np.ptp(theta[1][900:, 1]) > 0.05
    measured = np.asarray(kinds[5][2].measured)[0]
    assert np.ptp(measured[600:, 1]) == 0.0 and np.ptp(theta[5][600:, 1]) > 0.1


@pytest.mark.parametrize("k", [0.25, 0.5, 0.75])
def test_k_hat_is_unbiased_for_the_reading_it_belongs_to(k):
    sc = jaxfdi.make_scenarios([0.2, 0.3, 0.4], [1.2, 1.3, 1.4], fault=[k, k, k], onset=0.3, partial=[False, True])
    m = jaxfdi.simulate(sc, n_steps=2000, dtype=jnp.float64)
    sticking, mix = np.asarray(m.k_hat_sticking)[0], np.asarray(m.k_hat)[1]
    assert np.max(np.abs(sticking - k)) < 0.02 and np.max(np.abs(mix - k)) < 0.02, (sticking, mix)
    assert np.min(np.asarray(m.k_hat)[0]) > k + 0.15  # eq. 9 misreads the sticking joint (why both exist)


def single_fault_batch(noise: bool, n_per_class: int, seed: int = 0, mismatch: float = 0.0):
    """Every single actuator (blocked), encoder (bias, stuck, drift) and gripper fault, cycled."""
    return jaxfdi.sample_scenarios(
        (7 + 4) * n_per_class,
        seed=seed,
        faults=np.concatenate([np.zeros((1, 3)), np.eye(3)]),  # fault-free, A1, A2, A3, then the sensor cases
        sensor_faults=True,
        mismatch=mismatch,
        encoder_noise=2e-4 if noise else 0.0,
        gripper_noise=1e-3 if noise else 0.0,
    )


def test_diagnosis_encoders_only_is_ambiguous_and_with_the_gripper_isolates():
    sc = single_fault_batch(noise=False, n_per_class=3)
    enc = jaxfdi.simulate(sc, n_steps=3000, dtype=jnp.float64)
    grip = jaxfdi.simulate(sc, params=jaxfdi.default_params(outputs=ALL), n_steps=3000, dtype=jnp.float64)
    truth = np.asarray(enc.true_class)
    seen = np.asarray(enc.diagnosis) != 0
    act_or_enc = (truth >= 1) & (truth <= 6)
    assert seen[act_or_enc].mean() > 0.7  # the comparison covers real detections
    # with the encoders only an actuator and an encoder fault on one joint look alike: never a
    # confident answer, only ambiguous
    assert np.all(np.asarray(enc.diagnosis)[act_or_enc & seen] == code_of("ambiguous", 3))
    # with X_g every single actuator, encoder and gripper fault detected is told apart
    diag = np.asarray(grip.diagnosis)
    detected = diag != 0
    assert np.all(diag[detected] == truth[detected]), [(NAMES[t], NAMES[d]) for t, d in zip(truth, diag) if t != d]
    assert detected[truth > 0].mean() > 0.85 and not detected[truth == 0].any()


def test_noisy_mismatched_batch_diagnosis_and_false_alarms():
    # the claim at a test's size: encoders + X_g, noise, 5 % mismatch
    params = jaxfdi.default_params(outputs=ALL)
    sc = single_fault_batch(noise=True, n_per_class=30, seed=2, mismatch=0.05)
    m = jaxfdi.simulate(sc, params=params, n_steps=3000)
    clean = jaxfdi.simulate(dataclasses.replace(sc, encoder_noise=0 * sc.encoder_noise, gripper_noise=0 * sc.gripper_noise), params=params, n_steps=3000)
    truth = np.asarray(m.true_class)
    detectable = (truth > 0) & (np.asarray(clean.diagnosis) != 0)
    accuracy = np.asarray(m.diagnosis_correct)[detectable].mean()
    assert detectable.sum() > 250 and accuracy >= 0.95, accuracy
    free = jaxfdi.sample_scenarios(2000, seed=5, faults=np.zeros((1, 3)))
    fm = jaxfdi.simulate(free, params=params, n_steps=3000)
    alarms = np.asarray(fm.alarm).any(-1) | (np.asarray(fm.diagnosis) != 0)
    assert alarms.sum() <= 2, alarms.sum()  # at most 1 in 1000 fault-free runs


def test_diagnose_decision_rules():
    settings = jaxfdi.default_params(outputs=ALL, wait=10, window=20).diagnosis
    n = 1000
    grip = gripper_init(3, n, jnp.float64)
    never = np.full(3, n)

    def run(alarm, g=n, **sums):
        state = dataclasses.replace(grip, alarm_step=jnp.asarray(g, jnp.int32), **{k: jnp.asarray(v, jnp.float64) for k, v in sums.items()})
        code, step = diagnose(settings, jnp.asarray(alarm, jnp.int32), state, n)
        return NAMES[int(code)], int(step)

    assert run(never) == ("none", n)
    assert run([100, n, n]) == ("A1", 110)  # x_c1 alone, r_g silent for wait samples
    assert run([n, 100, n], g=105) == ("E2", 105)  # r_g within the wait
    assert run([100, 104, n]) == ("multiple", 104)
    assert run([100, n, 500]) == ("multiple", 500)  # a later alarm revises it
    assert run([n, n, 995]) == ("ambiguous", n)  # undecided at the end of the horizon
    # r_g first: the fit sums of a pure gripper bias b = (3, 4) mm over 20 samples, Jacobian
    # columns not parallel to it
    b = np.array([3e-3, 4e-3])
    jac = np.array([[-0.5, -0.2, 0.1], [1.0, 0.9, 0.6]])
    tau = np.arange(20.0)
    norm2, dot = np.sum(jac**2, 0), b @ jac
    sums = dict(r_sum=20 * b, rr=20 * b @ b, a00=20 * norm2, a01=norm2 * tau.sum(), a11=norm2 * (tau**2).sum(), b0=20 * dot, b1=dot * tau.sum())
    assert run(never, g=200, **sums) == ("G", 219)
    # an encoder-3 drift: r_g = J_3 d tau
    r = jac[:, 2][None, :] * 1e-4 * tau[:, None]
    sums = dict(
        r_sum=r.sum(0),
        rr=np.sum(r**2),
        a00=20 * norm2,
        a01=norm2 * tau.sum(),
        a11=norm2 * (tau**2).sum(),
        b0=(r @ jac).sum(0),
        b1=((r @ jac) * tau[:, None]).sum(0),
    )
    assert run(never, g=200, **sums) == ("E3", 219)
    # without the gripper a single x_c1 alarm is ambiguous at once
    enc_only = jaxfdi.default_params().diagnosis
    code, step = diagnose(enc_only, jnp.asarray([n, 300, n], jnp.int32), None, n)
    assert (NAMES[int(code)], int(step)) == ("ambiguous", 300)


def test_gripper_residual_is_the_kinematic_parity():
    sc = jaxfdi.make_scenarios([0.3, 0.4, 0.5], [1.0, 1.1, 1.2], encoder_noise=2e-4, gripper_noise=1e-3, seed=4, gripper_bias=[0.01, -0.02], gripper_onset=0.8)
    _, tr = jaxfdi.simulate(sc, params=jaxfdi.default_params(outputs=ALL), n_steps=1200, record=True, dtype=jnp.float64)
    y = np.asarray(tr.measured)
    phi = np.cumsum(y, -1)
    tip = np.stack([np.sum(ARM.lengths * np.cos(phi), -1), np.sum(ARM.lengths * np.sin(phi), -1)], -1)
    np.testing.assert_allclose(np.asarray(tr.gripper_residual), np.asarray(tr.gripper) - tip, atol=1e-12)
    shift = np.asarray(tr.gripper)[800:] - np.asarray(tr.tip)[800:]
    np.testing.assert_allclose(shift.mean(0), [0.01, -0.02], atol=2e-4)  # the bias, under 1 mm of noise


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(clear=[0.3, np.inf, np.inf]), "clear must come after"),
        (dict(encoder_bias=[np.nan, 0, 0]), "encoder_bias"),
        (dict(stagger=[-0.1, 0, 0]), "stagger"),
        (dict(partial="glue"), "partial"),
        (dict(gripper_bias=[0.01]), "gripper_bias"),
    ],
)
def test_bad_fault_settings_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        jaxfdi.make_scenarios([0.3, 0.4, 0.5], [1.0, 1.1, 1.2], onset=0.5, **kwargs)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(outputs=("theta1", "camera")), "unknown output 'camera'"),
        (dict(outputs=()), "at least one"),
        (dict(window=1), "window"),
        (dict(fit_margin=0.0), "fit_margin"),
    ],
)
def test_bad_diagnosis_settings_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        jaxfdi.default_params(**kwargs)


def test_simulate_refuses_a_tampered_scenario():
    sc = jaxfdi.make_scenarios([0.3, 0.4, 0.5], [1.0, 1.1, 1.2], onset=0.5)
    bad = dataclasses.replace(sc, sensor=dataclasses.replace(sc.sensor, bias=np.array([0.0, np.nan, 0.0])))
    with pytest.raises(ValueError, match="sensor.bias"):
        jaxfdi.simulate(bad, n_steps=10)


def test_tuned_gains_with_the_gripper_the_supervisor_and_the_coupled_arm(tmp_path):
    # features together: the shipped tuned gains from their params file, the gripper in the
    # detector (saved and read back), sensor and actuator faults, the supervisor; and the same
    # output set on the coupled arm
    tuned = jaxfdi.io.load_params(Path(__file__).resolve().parents[1] / "experiments" / "results" / "gain_tuning" / "tuned_params.json")
    params = dataclasses.replace(tuned, diagnosis=jaxfdi.default_params(outputs=ALL).diagnosis)
    jaxfdi.io.save_params(tmp_path / "p.json", params)
    params = jaxfdi.io.load_params(tmp_path / "p.json")
    assert params.diagnosis.outputs == ALL
    sc = single_fault_batch(noise=True, n_per_class=6, seed=8)
    m = jaxfdi.simulate(sc, params=params, n_steps=3000, supervisor=True)
    truth, diag = np.asarray(m.true_class), np.asarray(m.diagnosis)
    seen = diag != 0
    assert np.mean(diag[seen] == truth[seen]) > 0.9 and seen[truth > 0].mean() > 0.8
    actuator = (truth >= 1) & (truth <= 3) & np.asarray(m.isolation_correct)
    assert actuator.sum() > 10 and np.all(np.isfinite(np.asarray(m.final_tip_error)[actuator]))
    rigid = jaxfdi.sample_scenarios(24, seed=3, plant="rigid", sensor_faults=True, faults=np.zeros((1, 3)))
    mr = jaxfdi.simulate(rigid, params=jaxfdi.default_params(model="rigid", outputs=ALL), n_steps=1500)
    # the parity is kinematic: at the noise level on the fault-free coupled arm, and a gripper bias
    # is told apart as on the servos (the coupled arm's encoder faults move several x_c1: multiple)
    truth = np.asarray(mr.true_class)
    assert np.max(np.asarray(mr.gripper_peak)[truth == 0]) < 5e-3
    assert np.all(np.asarray(mr.diagnosis)[truth == code_of("G", 3)] == code_of("G", 3))
