"""``jaxfdi.data.replay``: a simulated run's recorded commands and encoder readings, replayed
offline, give the simulator's own residuals, statistics and alarms; padded batches replay each
recording as it would alone; recordings that cannot be replayed are refused."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

import jaxfdi
from jaxfdi import io
from jaxfdi.data import from_trajectory, load_recordings, pad_recordings, recording_columns, replay
from jaxfdi.fusion import LEAN

N_STEPS = 700
SCENARIOS = jaxfdi.make_scenarios(
    theta_start=[[0.2, 0.4, 0.3], [0.1, 0.5, 0.3], [0.3, 0.2, 0.6]],
    theta_goal=[[1.0, 1.2, 0.6], [0.8, 1.0, 0.1], [0.9, 0.9, 1.2]],
    move_start=0.05,
    move_duration=0.6,
    fault=[[0, 1.0, 0], [0, 0, 0], [1.0, 0, 0]],
    onset=[0.3, np.inf, 0.25],
    encoder_noise=2e-4,
    seed=[1, 2, 3],
)


@pytest.fixture(scope="module", params=["observer", "kalman"])
def simulated(request):
    params = jaxfdi.default_params(generator=request.param)
    # the lean layout: less compile time, the same numbers to rounding
    metrics, traj = jaxfdi.simulate(SCENARIOS, params=params, n_steps=N_STEPS, record=True, dtype=jnp.float64, layout=LEAN)
    return params, metrics, traj


def test_replay_of_a_simulated_run_gives_the_simulators_residuals_and_alarms(simulated):
    params, metrics, traj = simulated
    recs = from_trajectory(traj, SCENARIOS)
    out = replay(recs, params, theta0=np.asarray(SCENARIOS.theta_start), dtype=jnp.float64)
    x_c1 = np.asarray(traj.x_c1)
    tol = 1e3 * np.finfo(np.float64).eps * np.max(np.abs(x_c1))  # float64 rounding over the run
    np.testing.assert_allclose(out.residual, x_c1, rtol=0, atol=tol)
    np.testing.assert_allclose(out.stat, traj.stat, rtol=0, atol=tol)
    np.testing.assert_array_equal(out.alarm, traj.alarm)
    np.testing.assert_array_equal(out.alarm_time, metrics.alarm_time)
    np.testing.assert_array_equal(out.isolated, metrics.alarm)
    np.testing.assert_allclose(out.theta0_hat, metrics.theta0_hat, rtol=1e-12)
    # the faults are found on their joints, and not on the healthy run
    assert bool(out.isolated[0, 1]) and bool(out.isolated[2, 0]) and not np.any(out.isolated[1])
    assert 0.3 <= float(out.first_alarm[0]) < 0.4 and float(out.first_alarm[1]) == np.inf
    # fault labels of the recordings: the scenario's fault from its onset
    np.testing.assert_array_equal(recs[0].fault[:, 1], np.where(np.asarray(traj.t) >= 0.3, 1.0, 0.0))


def test_recordings_through_csv_files_replay_the_same(simulated, tmp_path):
    params, metrics, traj = simulated
    for rec in from_trajectory(traj, SCENARIOS):
        io.save_csv(tmp_path / f"run{rec.source[-2]}.csv", recording_columns(rec))
    out = replay(load_recordings(tmp_path, dt=float(params.dt)), params, dtype=jnp.float64)  # theta0: the first readings
    assert out.residual.shape == (3, N_STEPS, 3) and out.alarm_time.shape == (3, 3)
    np.testing.assert_array_equal(out.alarm_time, metrics.alarm_time)


def test_a_padded_batch_replays_each_recording_as_alone(simulated):
    params, _, traj = simulated
    recs = from_trajectory(traj, SCENARIOS)
    cut = 320  # recording 0 cut 20 ms after its fault
    short = dataclasses.replace(recs[0], **{k: getattr(recs[0], k)[:cut] for k in ("t", "y", "u", "x_g", "fault", "mask")})
    batch = pad_recordings([short, recs[1], recs[2]])
    out = replay(batch, params, theta0=np.asarray(SCENARIOS.theta_start), dtype=jnp.float64)
    x_c1 = np.asarray(traj.x_c1)
    tol = 1e3 * np.finfo(np.float64).eps * np.max(np.abs(x_c1))
    np.testing.assert_allclose(out.residual[:, :cut], x_c1[:, :cut], rtol=0, atol=tol)  # causal: the same first samples
    np.testing.assert_allclose(out.residual[1:], x_c1[1:], rtol=0, atol=tol)
    alarm = np.asarray(traj.alarm)
    assert alarm[0, cut - 1].any() and not alarm[0, cut - 40].any()  # the cut falls after the alarm: it is kept
    # on the padding the state stands still: no new alarm, the last residual held
    np.testing.assert_array_equal(out.alarm[0, cut:], np.broadcast_to(alarm[0, cut - 1], (N_STEPS - cut, 3)))
    np.testing.assert_array_equal(out.residual[0, cut:], np.broadcast_to(out.residual[0, cut - 1], (N_STEPS - cut, 3)))
    np.testing.assert_array_equal(out.mask, batch.mask)


def test_replay_refuses_what_it_cannot_run(simulated):
    params, _, traj = simulated
    rec = from_trajectory(traj, SCENARIOS)[0]
    torques = dataclasses.replace(rec, tau=rec.u, u=None)
    with pytest.raises(ValueError, match=r"simulated\[0\]: replay needs the commands u1..uJ in V"):
        replay(torques, params)
    slow = dataclasses.replace(rec, t=rec.t * 2)
    with pytest.raises(ValueError, match=r"sampled every 0\.002 s, but params.dt = 0\.001 s"):
        replay(slow, params)
    two = dataclasses.replace(rec, y=rec.y[:, :2], u=rec.u[:, :2])
    with pytest.raises(ValueError, match="2 joints, but params describe 3"):
        replay(two, params)
    with pytest.raises(ValueError, match=r"theta0 must have shape \(3,\) or \(1, 3\) rad"):
        replay(rec, params, theta0=[0.0, 0.1])
    with pytest.raises(ValueError, match="dtype must be float32 or float64"):
        replay(rec, params, dtype=jnp.int32)


REPLAY_SCRIPT = """
import json, sys
import numpy as np
import jax, jaxfdi
from jaxfdi.data import load_recordings, replay
params = jaxfdi.default_params()
out = replay(load_recordings(sys.argv[1], dt=float(params.dt)), params)
np.savez(sys.argv[2], residual=np.asarray(out.residual), alarm_time=np.asarray(out.alarm_time), isolated=np.asarray(out.isolated))
print(json.dumps(dict(devices=len(jax.devices()), used=len(out.residual.sharding.device_set))))
"""


def test_replay_uses_every_core_without_being_asked_with_the_same_alarms(simulated, tmp_path):
    import json
    import os
    import subprocess
    import sys

    params, _, traj = simulated
    if params.generator.name != "observer":
        pytest.skip("the split over devices does not depend on the generator: one is enough")
    logs = tmp_path / "logs"
    logs.mkdir()
    for rec in from_trajectory(traj, SCENARIOS):
        io.save_csv(logs / f"run{rec.source[-2]}.csv", recording_columns(rec))
    here = replay(load_recordings(logs, dt=float(params.dt)), params)  # float32, one device (the suite's)
    drop = ("XLA_FLAGS", "JAXFDI_KEEP_XLA_FLAGS", "JAXFDI_CPU")
    env = {k: v for k, v in os.environ.items() if k not in drop} | {"JAX_PLATFORMS": "cpu"}
    cores = len(os.sched_getaffinity(0))
    # as a user runs it (one device per core, 3 recordings padded to a multiple), and 4 devices (one recording short)
    for n, flags in ((cores, {}), (4, {"XLA_FLAGS": "--xla_force_host_platform_device_count=4"})):
        proc = subprocess.run(
            [sys.executable, "-c", REPLAY_SCRIPT, str(logs), str(tmp_path / "out.npz")], capture_output=True, text=True, env=env | flags, timeout=120
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert json.loads(proc.stdout.strip().splitlines()[-1]) == dict(devices=n, used=n)
        with np.load(tmp_path / "out.npz") as got:
            assert got["residual"].shape == (3, N_STEPS, 3)
            np.testing.assert_array_equal(got["alarm_time"], np.asarray(here.alarm_time))
            np.testing.assert_array_equal(got["isolated"], np.asarray(here.isolated))
            np.testing.assert_allclose(got["residual"], np.asarray(here.residual), rtol=1e-4, atol=1e-6)  # float32 rounding
