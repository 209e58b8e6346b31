"""Paper section 5, the diagnosis (``jaxfdi.core.diagnosis``): the gripper position in the FDI
structure (fig. 6), the gripper parity residual, the decision rules, and the diagnosis of
simulated batches with the encoders alone and with the gripper."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import jaxfdi
from jaxfdi.core.diagnosis import class_names, code_of, diagnose, gripper_init

ARM = jaxfdi.Arm()


ALL = ("theta1", "theta2", "theta3", "gripper")
NAMES = class_names(3)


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
    assert run([100, 104, n]) == ("multiple", 114)  # no r_g within COUPLED_GRACE of the second alarm
    # several x_c1 at once with r_g (an encoder step on the coupled arm): r_g's direction, a
    # constant offset along J_2 over the window of 20 samples, names the encoder
    jac = np.array([[-0.5, -0.2, 0.1], [1.0, 0.9, 0.6]])
    r = -0.02 * jac[:, 1]
    norm2, dot = np.sum(jac**2, 0), r @ jac
    step = dict(r_sum=20 * r, rr=20 * r @ r, a00=20 * norm2, b0=20 * dot)
    assert run([100, 101, 101], g=102, **step) == ("E2", 121)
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
        (dict(outputs=("theta1", "camera")), "unknown output 'camera'"),
        (dict(outputs=()), "at least one"),
        (dict(window=1), "window"),
        (dict(fit_margin=0.0), "fit_margin"),
    ],
)
def test_bad_diagnosis_settings_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        jaxfdi.default_params(**kwargs)


def test_tuned_gains_with_the_gripper_the_supervisor_and_the_coupled_arm(tmp_path):
    # features together: the shipped tuned gains from their params file, the gripper in the
    # detector (saved and read back), sensor and actuator faults, the supervisor; and the same
    # output set on the coupled arm
    tuned = jaxfdi.io.load_params(Path(__file__).resolve().parents[2] / "experiments" / "results" / "gain_tuning" / "tuned_params.json")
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
    # is told apart as on the servos (the coupled arm's encoder faults move several x_c1 at once:
    # r_g's direction names the encoder)
    truth = np.asarray(mr.true_class)
    assert np.max(np.asarray(mr.gripper_peak)[truth == 0]) < 5e-3
    assert np.all(np.asarray(mr.diagnosis)[truth == code_of("G", 3)] == code_of("G", 3))
