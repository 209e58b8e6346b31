"""``jaxfdi.data.calibrate_on_recordings``: each joint's threshold is the largest peak window
minimum of the replayed statistic over the fault-free recordings (against a plain loop over
``replay``'s ``stat``), padded batches and chunks included; after it no calibration recording
alarms, a faulty one still does, and a threshold a hair lower alarms; bad input is refused."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxfdi
from jaxfdi import data
from jaxfdi.fusion import LEAN

N_STEPS = 600
REAL = dict(tau=(0.055, 0.036, 0.033), gain=(1.1, 1.1, 1.6))  # the real servos ~10 % off the nominal model: healthy residuals
FREE = jaxfdi.make_scenarios(
    theta_start=[[0.2, 0.4, 0.3], [0.1, 0.5, 0.3], [0.3, 0.2, 0.6], [0.5, 0.1, 0.2], [0.6, 0.6, 0.1]],
    theta_goal=[[1.0, 1.2, 0.6], [0.8, 1.0, 0.1], [0.9, 0.9, 1.2], [0.2, 0.9, 1.0], [1.4, 0.2, 0.7]],
    move_start=0.05,
    move_duration=[0.5, 0.4, 0.45, 0.35, 0.5],
    encoder_noise=2e-4,
    seed=[1, 2, 3, 4, 5],
    **REAL,
)
FAULTY = jaxfdi.make_scenarios(
    theta_start=[[0.2, 0.3, 0.4]],
    theta_goal=[[1.1, 1.0, 0.9]],
    move_start=0.05,
    move_duration=0.5,
    fault=[[0, 1.0, 0]],
    onset=0.25,
    encoder_noise=2e-4,
    seed=9,
    **REAL,
)


@pytest.fixture(scope="module")
def recordings():
    params = jaxfdi.default_params()
    out = []
    for sc in (FREE, FAULTY):
        _, traj = jaxfdi.simulate(sc, params=params, n_steps=N_STEPS, record=True, dtype=jnp.float64, layout=LEAN)
        out.append(data.from_trajectory(traj, sc))
    free = out[0]
    # one recording shorter: its padding must not count
    free[3] = dataclasses.replace(free[3], **{k: getattr(free[3], k)[:400] for k in ("t", "y", "u", "x_g", "fault", "mask")})
    return params, free, out[1]


def reference_peaks(stat: np.ndarray, lengths, hold: int) -> np.ndarray:
    """Peak over the windows of ``hold`` recorded samples of their minimum, a plain loop."""
    peaks = np.full((stat.shape[0], stat.shape[2]), -np.inf)
    for b, n_rec in enumerate(lengths):
        for j in range(stat.shape[2]):
            for n in range(hold - 1, n_rec):
                peaks[b, j] = max(peaks[b, j], min(stat[b, n - hold + 1 : n + 1, j]))
    return peaks


def test_thresholds_are_the_largest_window_peaks_of_the_replayed_statistic(recordings):
    params, free, _ = recordings
    hold = int(params.detector.hold)
    out = data.replay(free, params, dtype=jnp.float64)
    want = reference_peaks(np.asarray(out.stat), [len(r.t) for r in free], hold)
    assert np.all(np.isfinite(want)) and np.all(want.max(0) > 0)
    np.testing.assert_array_equal(data.recording_peaks(free, params, dtype=jnp.float64), want)
    np.testing.assert_array_equal(data.recording_peaks(free, params, dtype=jnp.float64, chunk=2), want)  # chunks, the last filled up
    np.testing.assert_array_equal(data.recording_peaks(data.pad_recordings(free), params, dtype=jnp.float64), want)
    calibrated = data.calibrate_on_recordings(free, params, dtype=jnp.float64)
    np.testing.assert_array_equal(calibrated.detector.threshold, want.max(0))
    # nothing else changes
    rest = dataclasses.replace(calibrated, detector=dataclasses.replace(calibrated.detector, threshold=params.detector.threshold))
    assert jax.tree_util.tree_structure(rest) == jax.tree_util.tree_structure(params)
    for got, leaf in zip(jax.tree_util.tree_leaves(rest), jax.tree_util.tree_leaves(params)):
        np.testing.assert_array_equal(got, leaf)


def test_after_calibration_no_calibration_recording_alarms_and_a_faulty_one_does(recordings):
    params, free, faulty = recordings
    calibrated = data.calibrate_on_recordings(free, params, dtype=jnp.float64)
    assert not np.any(data.replay(free, calibrated, dtype=jnp.float64).isolated)
    out = data.replay(faulty, calibrated, dtype=jnp.float64)
    # the blocked joint alarms after its onset (five calibration recordings leave each joint's
    # threshold below about one new healthy recording in six: the others are not checked)
    assert bool(out.isolated[0, 1]) and 0.25 <= float(out.alarm_time[0, 1]) < 0.3
    # the threshold is tight: a hair below the largest peak, that recording alarms on that joint
    peaks = data.recording_peaks(free, params, dtype=jnp.float64)
    b, j = np.unravel_index(np.argmax(peaks / peaks.max(0)), peaks.shape)
    lower = np.asarray(calibrated.detector.threshold).copy()
    lower[j] *= 1 - 1e-9
    looser = dataclasses.replace(calibrated, detector=dataclasses.replace(calibrated.detector, threshold=lower))
    alarmed = np.asarray(data.replay(free, looser, dtype=jnp.float64).isolated)
    assert alarmed[b, j] and alarmed.sum() == 1


def test_float32_calibration_is_quiet_on_its_recordings(recordings):
    params, free, _ = recordings
    calibrated = data.calibrate_on_recordings(free, params)  # float32, as replay's default
    assert calibrated.detector.threshold.dtype == np.float64
    assert not np.any(data.replay(free, calibrated).isolated)


def test_bad_calibration_recordings_are_refused(recordings):
    params, free, faulty = recordings
    with pytest.raises(ValueError, match="recordings: no fault-free recordings"):
        data.calibrate_on_recordings([], params)
    with pytest.raises(ValueError, match=r"simulated\[0\]: recordings.fault labels joint 2 faulty \(k2 = 1\) from sample 250"):
        data.calibrate_on_recordings(free[:2] + faulty, params)
    two = [dataclasses.replace(r, y=r.y[:, :2], u=r.u[:, :2], fault=r.fault[:, :2]) for r in free[:2]]
    with pytest.raises(ValueError, match=r"recordings.y: 2 joints \(y1..y2\), but params.detector.threshold has 3"):
        data.calibrate_on_recordings(two, params)
    with pytest.raises(ValueError, match="needs the commands u1..uJ"):
        data.calibrate_on_recordings([dataclasses.replace(r, u=None, tau=r.u) for r in free[:2]], params)
    with pytest.raises(ValueError, match="chunk"):
        data.calibrate_on_recordings(free, params, chunk=0)
