"""``jaxfdi.identify.rigid``: the coupled arm identified from jaxfdi's own rigid-plant recordings
(closed loop, encoder noise 2e-4 rad) predicts the validation torques, and from the voltages
alone the validation voltages, within 2 % RMS of their RMS; the identifiable base parameters
come out near the truth's and the unidentifiable ones are named; the gradient matches central
differences; bad input is refused."""

import dataclasses
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxfdi
from jaxfdi import data
from jaxfdi.dynamics import motor_torque, rigid_arm
from jaxfdi.fusion import LEAN
from jaxfdi.identify import rigid as R
from jaxfdi.identify.base import regressor, standard_parameters

# the true arm, 5-25 % away from the nominal rigid_arm() the fit starts from
TRUE = rigid_arm(
    masses=(3.3, 1.8, 1.1),
    com=(0.45, 0.42, 0.27),
    inertia=(0.27, 0.1, 0.033),
    armature=(0.22, 0.09, 0.055),
    viscous=(0.25, 0.08, 0.06),
    coulomb=(0.35, 0.17, 0.12),
)


@pytest.fixture(scope="module")
def runs():
    """Six fault-free closed-loop runs of 2.5 s: the voltage recordings, and torque recordings
    (the true motors' torque at the true velocity, as a joint torque sensor reads it)."""
    sc = jaxfdi.sample_scenarios(6, seed=5, plant="rigid", rigid=TRUE, mismatch=0.0, encoder_noise=2e-4, faults=[[0, 0, 0]], duration_range=(0.8, 1.2))
    _, traj = jaxfdi.simulate(sc, n_steps=2500, record=True, dtype=jnp.float64, layout=LEAN)
    volts = data.from_trajectory(traj, sc)
    omega = np.gradient(np.asarray(traj.theta), 1e-3, axis=1)
    tau = np.asarray(motor_torque(TRUE, omega, np.asarray(traj.u)))
    return volts, [dataclasses.replace(r, tau=tau[i], u=None) for i, r in enumerate(volts)]


def true_base(fit):
    """The truth's base parameters on the fit's regressor columns, by name."""
    values = standard_parameters(TRUE)
    if "k_omega1" in fit.base.names:
        values = np.concatenate([values, np.asarray(R.motor_gains(TRUE, jnp.float64)[1])])
    return dict(zip(fit.base.base, fit.base.of(values)))


def test_torques_predicted_within_two_percent_and_the_base_parameters_identified(runs):
    fit = R.fit_rigid(runs[1], validation=[5])
    assert fit.signal == "tau" and fit.fields == R.MECHANICS
    assert np.all(fit.validation_error < 0.02) and fit.validation_total < 0.02, fit.validation_error
    assert np.all(fit.train_error < 0.02) and fit.validation == ("simulated[5]",)
    assert fit.base.rank == 14 and fit.base.unidentifiable[:2] == ("armature1: only in Izz1 + 1 armature1", "m1: no effect")
    # the base parameters the motion excites most come out near the truth's
    got, ref = dict(zip(fit.base.base, fit.base.values)), true_base(fit)
    for name in ("mc1 + 1 m2 + 1 m3", "mc2 + 0.8 m3", "mc3"):  # the gravity moments: 1 %
        assert abs(got[name] / ref[name] - 1) < 0.01, (name, got[name], ref[name])
    assert fit.uncertainty.null_directions  # masses, centres, inertias: not all identifiable
    assert set(fit.as_dict()["arm"]) == set(R.MECHANICS)


def test_levenberg_marquardt_reaches_the_same_fit_in_fewer_evaluations(runs):
    lbfgs, lm = (R.fit_rigid(runs[1], validation=[5], method=m) for m in ("lbfgs", "levenberg_marquardt"))
    assert lm.minimum.converged and lm.minimum.evals < lbfgs.minimum.evals / 2, (lm.minimum.evals, lbfgs.minimum.evals)
    # the same minimum of the same loss: the predictions agree to well inside the 2 % claim
    np.testing.assert_allclose(lm.validation_error, lbfgs.validation_error, rtol=0.02)
    assert lm.base.rank == lbfgs.base.rank == 14


def test_voltages_predicted_within_two_percent_with_the_scale_named(runs):
    fit = R.fit_rigid(runs[0], validation=[5])
    assert fit.signal == "u" and fit.fields == R.MECHANICS + R.MOTOR
    assert np.all(fit.validation_error < 0.02) and fit.validation_total < 0.02, fit.validation_error
    assert "k_omega1: only in viscous1 + 1 k_omega1" in fit.base.unidentifiable and fit.base.unidentifiable[-1].startswith("scale:")
    # the voltages fix the parameters up to one factor: the ratios of the gravity moments
    got = dict(zip(fit.base.base, fit.base.values))
    ref = true_base(fit)
    ratio = got["mc2 + 0.8 m3"] / got["mc1 + 1 m2 + 1 m3"]
    assert abs(ratio / (ref["mc2 + 0.8 m3"] / ref["mc1 + 1 m2 + 1 m3"]) - 1) < 0.01


def test_gradient_of_the_loss_matches_central_differences(runs):
    rec = data.pad_recordings([dataclasses.replace(r, t=r.t[:700], y=r.y[:700], u=r.u[:700], mask=r.mask[:700]) for r in runs[0][:2]])
    d = R.motion(rec, "u", 101, 3, jnp.float64)
    fields = R.MECHANICS + R.MOTOR
    d["template"] = rigid_arm()
    z = jnp.asarray(R.encode(rigid_arm(), fields)) + 0.05 * jnp.sin(jnp.arange(24.0))
    loss = jax.jit(lambda z_: R.rigid_loss(z_, d, fields, True))
    grad = np.asarray(jax.jit(jax.grad(lambda z_: R.rigid_loss(z_, d, fields, True)))(z))
    h = 1e-6
    fd = np.array([(float(loss(z + h * e)) - float(loss(z - h * e))) / (2 * h) for e in np.eye(24)])
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-8 * np.abs(grad).max())
    # the regressor of the fit's samples is the one of the base-parameter analysis
    assert np.asarray(regressor(TRUE, d["q"], d["v"], d["a"])).shape == (d["q"].shape[0] * 3, 18)


def test_bad_input_is_refused(runs):
    volts, torques = runs
    for kwargs, msg in (
        (dict(recordings=torques[:2], fields=("masses", "back_emf")), "do not act on recorded joint torques"),
        (dict(recordings=torques[:2], fields=("mass",)), "fields must be distinct names"),
        (dict(recordings=torques[:2], signal="u"), "signal 'u' is not recorded"),
        (dict(recordings=torques[:2], signal="current"), "signal must be one of"),
        (
            dict(
                recordings=torques[:2],
                nominal=rigid_arm(
                    lengths=(1.0, 0.8),
                    masses=(1.0, 1.0),
                    com=(0.5, 0.4),
                    inertia=(0.1, 0.1),
                    armature=(0.1, 0.1),
                    viscous=(0.1, 0.1),
                    coulomb=(0.1, 0.1),
                    coulomb_width=(0.01, 0.01),
                    gear=(100.0, 100.0),
                    torque_constant=(0.01, 0.01),
                    resistance=(0.01, 0.01),
                    back_emf=(0.01, 0.01),
                ),
            ),
            "nominal arm has 2 joints",
        ),
        (dict(recordings=torques[:2], smoothing=5.0), "fewer than the differentiator's window"),
    ):
        with pytest.raises(ValueError, match=re.escape(msg)):
            R.fit_rigid(**kwargs)
