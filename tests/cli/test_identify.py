"""``jaxfdi identify``: logs in, the identified model out as a params file that
``jaxfdi.io.load_params`` and ``jaxfdi replay --params`` read, the report as a table or JSON,
and bad input refused with ``error: ...`` and exit status 2."""

import dataclasses
import json

import jax.numpy as jnp
import numpy as np
import pytest

import jaxfdi
from jaxfdi import data, io
from jaxfdi.cli import main
from jaxfdi.fusion import LEAN

TAU, GAIN = np.array([0.06, 0.035, 0.034]), np.array([1.1, 1.3, 1.35])


@pytest.fixture(scope="module")
def servo_logs(tmp_path_factory):
    """Four closed-loop runs of 3 s of one servo arm as CSV files, as a logger writes them."""
    folder = tmp_path_factory.mktemp("servo_logs")
    sc = jaxfdi.sample_scenarios(4, seed=2, tau=TAU, gain=GAIN, mismatch=0.0, encoder_noise=2e-4, faults=[[0, 0, 0]])
    _, traj = jaxfdi.simulate(sc, n_steps=3000, record=True, dtype=jnp.float64, layout=LEAN)
    for b, rec in enumerate(data.from_trajectory(traj, sc)):
        io.save_csv(folder / f"run{b}.csv", data.recording_columns(rec))
    return folder


def test_servo_logs_to_a_params_file_that_replay_reads(servo_logs, tmp_path, capsys):
    out = tmp_path / "identified.json"
    assert main(["identify", str(servo_logs), "--plant", "servo", "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "| joint | tau (s) | K (rad/s/V) |" in printed and "| 3 | 0.03" in printed and "params written to" in printed and "condition number" in printed
    params = io.load_params(out)
    report = json.loads(out.read_text())["identification"]
    assert report["plant"] == "servo" and report["validation"] == [str(servo_logs / "run3.csv")]
    np.testing.assert_allclose(report["tau"], TAU, rtol=0.01)
    np.testing.assert_allclose(report["gain"], GAIN, rtol=0.01)
    np.testing.assert_allclose(params.observer.model.a, jaxfdi.core.plant.servo_zoh(report["tau"], report["gain"], 1e-3).a)
    np.testing.assert_array_equal(params.detector.threshold, jaxfdi.default_params().detector.threshold)  # the rest: the defaults
    assert main(["replay", str(servo_logs), "--params", str(out), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 4 and all(r["isolated"] == [] for r in rows)  # fault-free logs, the identified model: no alarm
    again = tmp_path / "again.json"  # the same fit (compiled once), the report as JSON on stdout
    assert main(["identify", str(servo_logs), "--json", "--out", str(again), "--no-progress"]) == 0
    assert json.loads(capsys.readouterr().out) == json.loads(again.read_text())["identification"] == json.loads(out.read_text())["identification"]


def test_rigid_logs_to_a_params_file_with_the_coupled_arm(tmp_path, capsys):
    sc = jaxfdi.sample_scenarios(3, seed=4, plant="rigid", mismatch=0.0, encoder_noise=2e-4, faults=[[0, 0, 0]], duration_range=(0.8, 1.0))
    _, traj = jaxfdi.simulate(sc, n_steps=1500, record=True, dtype=jnp.float64, layout=LEAN)
    logs = tmp_path / "logs"
    for b, rec in enumerate(data.from_trajectory(traj, sc)):
        io.save_npz(logs / f"arm{b}.npz", **data.recording_columns(rec))
    out = tmp_path / "rigid.json"
    assert main(["identify", str(logs), "--plant", "rigid", "--out", str(out), "--no-progress", "--max-evals", "300"]) == 0
    printed = capsys.readouterr().out
    assert "base parameters identified: 14 of 21" in printed and "scale: the voltages" in printed and "| masses |" in printed
    params = io.load_params(out)
    report = json.loads(out.read_text())["identification"]
    assert isinstance(params.observer.model, jaxfdi.dynamics.RigidArm) and report["signal"] == "u"
    np.testing.assert_allclose(params.observer.model.masses, report["arm"]["masses"])
    assert report["validation_total"] < 0.03


def test_bad_input_is_an_error_line_and_exit_2(servo_logs, tmp_path, capsys):
    torque_only = tmp_path / "torque.csv"
    rec = data.load_recording(servo_logs / "run0.csv")
    io.save_csv(torque_only, data.recording_columns(dataclasses.replace(rec, tau=rec.u, u=None)))
    other_dt = tmp_path / "dt2.json"
    io.save_params(other_dt, jaxfdi.default_params(dt=2e-3))
    for argv, msg in (
        ([str(tmp_path / "missing.csv")], "missing.csv"),
        ([str(servo_logs), "--validation", "1.5"], "--validation must be a fraction"),
        ([str(servo_logs), "--window", "0"], "--window must be > 0"),
        ([str(servo_logs), "--signal", "tau"], "--signal is for --plant rigid"),
        ([str(servo_logs), "--plant", "rigid", "--offset"], "--offset is for --plant servo"),
        ([str(torque_only)], "needs the commands u1..uJ"),
        ([str(servo_logs), "--params", str(other_dt)], "is not its sample time"),
        ([str(servo_logs), "--max-evals", "0"], "--max-evals must be >= 1"),
    ):
        assert main(["identify", *argv, "--out", str(tmp_path / "x.json"), "--no-progress"]) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("error: ") and msg in err and "Traceback" not in err, err
    assert not (tmp_path / "x.json").exists()
