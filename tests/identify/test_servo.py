"""``jaxfdi.identify.servo``: the servos identified from closed-loop recordings of jaxfdi's own
simulator (true values away from the defaults, encoder noise 2e-4 rad) to 1 %, the validation
recording reproduced to the noise, the offset found, the discretisation and the initial-state
elimination against independent references, the gradient against central differences, the
unidentifiable parameters named and bad input refused."""

import dataclasses
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxfdi
from jaxfdi import data
from jaxfdi.core.plant import servo_matrices, zoh
from jaxfdi.fusion import LEAN
from jaxfdi.identify import servo as S
from jaxfdi.identify import stats

TAU = np.array([0.062, 0.034, 0.036])  # s, the defaults are (0.05, 0.04, 0.03)
GAIN = np.array([1.13, 1.32, 1.28])  # rad/s/V, the defaults (1.0, 1.2, 1.5)
NOISE = 2e-4  # rad


@pytest.fixture(scope="module")
def recordings():
    """Six fault-free closed-loop runs of 10 s of one servo arm (no mismatch between runs)."""
    sc = jaxfdi.sample_scenarios(6, seed=11, tau=TAU, gain=GAIN, mismatch=0.0, encoder_noise=NOISE, faults=[[0, 0, 0]])
    _, traj = jaxfdi.simulate(sc, n_steps=10_000, record=True, dtype=jnp.float64, layout=LEAN)
    return data.from_trajectory(traj, sc)


def test_servo_identified_within_one_percent_and_validation_reproduced_to_the_noise(recordings):
    fit = S.fit_servo(recordings, validation=[5])  # from the nominal servos, 10-24 % off
    assert np.all(np.abs(fit.tau / TAU - 1) < 0.01) and np.all(np.abs(fit.gain / GAIN - 1) < 0.01), (fit.tau, fit.gain)
    # the standard errors are honest: the errors are within 4 of them, and they are small
    err = np.concatenate([fit.tau - TAU, fit.gain - GAIN])
    assert np.all(np.abs(err) < 4 * fit.uncertainty.std_error) and np.all(fit.uncertainty.std_error < 0.005 * np.concatenate([TAU, GAIN]))
    # the held-out run, in its windows and simulated whole from its initial state, is the noise
    assert np.all(fit.validation_rms < 3 * NOISE) and np.all(fit.simulation_rms < 3 * NOISE)
    assert np.all(np.abs(fit.train_rms / NOISE - 1) < 0.05) and abs(fit.uncertainty.sigma / NOISE - 1) < 0.05
    assert fit.validation == ("simulated[5]",) and len(fit.train) == 5 and fit.minimum.converged
    assert fit.uncertainty.unidentifiable == () and 1 < fit.uncertainty.condition < 1e6
    # the observer's nominal model: the identified servos, discretised
    np.testing.assert_array_equal(fit.model().b, jaxfdi.core.plant.servo_zoh(fit.tau, fit.gain, 1e-3).b)
    d = fit.as_dict()
    assert d["plant"] == "servo" and set(d["uncertainty"]["parameters"]) == {f"{k}{j}" for k in ("tau", "K") for j in (1, 2, 3)}


def test_an_input_offset_is_found(recordings):
    offset = np.array([0.02, -0.015, 0.01])  # V the logger missed: the plant saw u + offset
    shifted = [dataclasses.replace(r, u=r.u - offset, y=r.y[:4000], t=r.t[:4000], mask=r.mask[:4000]) for r in recordings[:4]]
    for rec in shifted:
        object.__setattr__(rec, "u", rec.u[:4000])
    fit = S.fit_servo(shifted, offset=True, validation=0.0)
    np.testing.assert_allclose(fit.offset, offset, rtol=0, atol=1e-3)
    assert np.all(np.abs(fit.tau / TAU - 1) < 0.02) and np.all(np.abs(fit.gain / GAIN - 1) < 0.02)
    assert np.isnan(fit.validation_rms).all() and fit.uncertainty.names[-3:] == ("c1", "c2", "c3")


def test_discretisation_and_responses_match_the_matrix_exponential():
    tau, gain, dt = np.array([0.05, 0.013, 0.2]), np.array([1.0, 2.5, 0.7]), 1e-3
    a_ref, b_ref = zoh(*servo_matrices(tau, gain), dt)  # scipy.linalg.expm of the augmented matrix
    a, b = S.servo_coefficients(jnp.asarray(tau), jnp.asarray(gain), dt)
    np.testing.assert_allclose(np.stack([np.stack(r, -1) for r in a], -2), a_ref, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(np.stack(b, -1), b_ref, rtol=1e-10)
    u = np.random.default_rng(0).normal(size=(2, 40, 3))
    forced, free = S.responses(jnp.asarray(tau), jnp.asarray(gain), jnp.asarray([0.1, 0.0, -0.2]), jnp.asarray(u), dt)
    x = np.zeros((2, 3, 2))
    for k in range(40):  # a numpy recursion with the expm matrices
        np.testing.assert_allclose(forced[:, k], x[..., 0], rtol=0, atol=1e-13)
        x = np.einsum("jmn,bjn->bjm", a_ref, x) + b_ref[None] * (u[:, k] + [0.1, 0.0, -0.2])[..., None]
    t = np.arange(40) * dt
    np.testing.assert_allclose(free[0], tau * (1 - np.exp(-t[:, None] / tau)), rtol=1e-10, atol=1e-15)  # closed form


def test_each_window_starts_from_its_least_squares_initial_state():
    tau, gain, dt = jnp.asarray([0.05, 0.04]), jnp.asarray([1.0, 1.5]), 1e-3
    rng = np.random.default_rng(1)
    u = rng.normal(size=(3, 60, 2))
    forced, free = (np.asarray(x) for x in S.responses(tau, gain, jnp.zeros(2), jnp.asarray(u), dt))
    y = forced + 0.3 + 2.0 * free + rng.normal(size=forced.shape) * 1e-3  # initial angle 0.3, velocity 2
    weight = np.ones((3, 60))
    weight[2, 30:] = 0.0  # a masked tail
    r = np.asarray(S.window_residuals(tau, gain, jnp.zeros(2), jnp.asarray(y), jnp.asarray(u), jnp.asarray(weight), dt))
    for w in range(3):  # numpy lstsq of [1, free] on the weighted samples
        for j in range(2):
            keep = weight[w] > 0
            design = np.stack([np.ones(keep.sum()), free[w, keep, j]], -1)
            coef = np.linalg.lstsq(design, y[w, keep, j] - forced[w, keep, j], rcond=None)[0]
            np.testing.assert_allclose(r[w, keep, j], y[w, keep, j] - forced[w, keep, j] - design @ coef, rtol=0, atol=1e-12)
            assert np.all(r[w, ~keep, j] == 0) and abs(coef[0] - 0.3) < 2e-3
    assert S.windows(data.pad_recordings([recording(61), recording(9)]), 20)[2].sum(axis=1).tolist() == [20, 20, 20, 1 * 0, 9, 0, 0, 0]


def recording(n, u=None):
    t = np.arange(n) * 1e-3
    u = np.zeros((n, 2)) if u is None else u
    return data.Recording(t=t, y=np.zeros((n, 2)), u=u, tau=None, x_g=None, fault=None, mask=np.ones(n, bool), start=np.asarray(0.0), source=f"r{n}")


def test_gradient_of_the_loss_matches_central_differences(recordings):
    rec = stats.take(data.pad_recordings([dataclasses.replace(r, t=r.t[:600], y=r.y[:600], u=r.u[:600], mask=r.mask[:600]) for r in recordings[:2]]), [0, 1])
    d = S.servo_data(rec, 150, jnp.float64)
    z = jnp.asarray(np.r_[np.log([0.05, 0.04, 0.03, 1.0, 1.2, 1.5]), 0.01, -0.02, 0.0])
    grad = np.asarray(jax.jit(jax.grad(S.servo_loss))(z, d))
    loss, h = jax.jit(S.servo_loss), 1e-6
    fd = [(float(loss(z + h * e, d)) - float(loss(z - h * e, d))) / (2 * h) for e in np.eye(9)]
    np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-9 * np.abs(grad).max())


def test_a_joint_that_never_moves_is_named_unidentifiable(recordings):
    rec = data.pad_recordings([dataclasses.replace(r, t=r.t[:2000], y=r.y[:2000], u=r.u[:2000], mask=r.mask[:2000]) for r in recordings[:2]])
    u, y = np.array(rec.u), np.array(rec.y)
    u[..., 2], y[..., 2] = 0.0, 0.5  # joint 3 is never commanded and stands still: nothing of tau3, K3
    d = S.servo_data(dataclasses.replace(rec, u=u, y=y), 250, jnp.float64)
    report = S.servo_uncertainty((TAU, GAIN, np.zeros(3)), d, offset=False)
    assert set(report.unidentifiable) == {"tau3", "K3"} and report.condition > 1e20
    assert np.all(np.isinf(report.std_error[[2, 5]])) and np.all(np.isfinite(report.std_error[[0, 1, 3, 4]]))
    assert len(report.null_directions) == 2 and all(set(n.split()) & {"tau3", "K3"} for n in report.null_directions)


def test_bad_input_is_refused(recordings):
    torque_only = dataclasses.replace(recordings[0], tau=recordings[0].u, u=None)
    for kwargs, msg in (
        (dict(recordings=[torque_only]), "needs the commands u1..uJ"),
        (dict(recordings=recordings[:2], window=0.0), "window (s)"),
        (dict(recordings=recordings[:2], validation=[0, 1]), "at least one must remain"),
        (dict(recordings=recordings[:2], validation=[4]), "validation indices"),
        (dict(recordings=recordings[:2], tau=[0.05, -1.0, 0.03]), "start tau"),
        (dict(recordings=recordings[:2], method="newton"), "method must be one of"),
        (dict(recordings=recordings[:2], validation=1.5), "validation (fraction"),
    ):
        with pytest.raises(ValueError, match=re.escape(msg)):
            S.fit_servo(**kwargs)
