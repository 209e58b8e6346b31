"""``jaxfdi replay``: recorded logs through the FDI structure of a params file, per recording
the alarms, isolated joints and times as a table or JSON (the simulator's own alarms, for logs
of simulated runs), a figure per recording with ``--out``, bad input refused with exit 2."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

import jaxfdi
from jaxfdi import data, io
from jaxfdi.cli import main
from jaxfdi.fusion import LEAN

SCENARIOS = jaxfdi.make_scenarios(
    theta_start=[[0.2, 0.4, 0.3], [0.1, 0.5, 0.3]],
    theta_goal=[[1.0, 1.2, 0.6], [0.8, 1.0, 0.1]],
    fault=[[0, 1, 0], [0, 0, 0]],
    onset=[0.6, np.inf],
    encoder_noise=2e-4,
    seed=[1, 2],
)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("logs")
    metrics, traj = jaxfdi.simulate(SCENARIOS, n_steps=1200, record=True, dtype=jnp.float64, layout=LEAN)
    for b, rec in enumerate(data.from_trajectory(traj, SCENARIOS)):
        io.save_csv(folder / f"run{b}.csv", data.recording_columns(rec))
    return folder, metrics


def test_the_table_and_json_give_the_simulators_alarms(logs, capsys):
    folder, metrics = logs
    assert main(["replay", str(folder)]) == 0
    printed = capsys.readouterr().out
    assert "| recording | samples | first alarm (s) | isolated |" in printed and "fault start (s) | delay (s) |" in printed
    assert f"| {folder / 'run0.csv'} | 1200 | 0.606 | 2 |" in printed and f"| {folder / 'run1.csv'} | 1200 | - | - |" in printed
    assert main(["replay", str(folder / "run0.csv"), str(folder / "run1.csv"), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["isolated"] for r in rows] == [[2], []]
    np.testing.assert_allclose(rows[0]["alarm_time"][1], float(metrics.alarm_time[0, 1]), atol=1.5e-3)  # float32 replay: within a sample
    assert rows[0]["fault_start"] == [None, 0.6, None] and rows[0]["delay"][1] == pytest.approx(rows[0]["alarm_time"][1] - 0.6)
    assert rows[1]["first_alarm"] is None and rows[1]["alarm_time"] == [None] * 3 and rows[0]["samples"] == 1200


def test_out_writes_the_numbers_and_a_figure_per_recording(logs, tmp_path, capsys):
    folder, _ = logs
    params = tmp_path / "params.json"
    io.save_params(params, jaxfdi.default_params())
    out = tmp_path / "out"
    assert main(["replay", str(folder), "--params", str(params), "--out", str(out)]) == 0
    assert "written:" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == ["replay.json", "replay_0_run0.png", "replay_1_run1.png"]
    saved = json.loads((out / "replay.json").read_text())
    assert saved["params"] == str(params) and [r["isolated"] for r in saved["recordings"]] == [[2], []]
    assert (out / "replay_0_run0.png").stat().st_size > 10_000


def test_bad_input_is_an_error_line_and_exit_2(logs, tmp_path, capsys):
    folder, _ = logs
    other_dt = tmp_path / "dt2.json"
    io.save_params(other_dt, jaxfdi.default_params(dt=2e-3))
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    for argv, msg in (
        ([str(folder), "--params", str(tmp_path / "missing.json")], "missing.json"),
        ([str(tmp_path / "none.csv")], "none.csv"),
        ([str(folder), "--params", str(other_dt)], "is not its sample time"),
        ([str(folder), "--out", str(a_file)], "is a file, not a folder"),
    ):
        assert main(["replay", *argv]) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("error: ") and msg in err and "Traceback" not in err, err


def test_calibrate_sets_the_thresholds_on_fault_free_logs_first(logs, tmp_path, capsys):
    folder, _ = logs
    out = tmp_path / "out"
    assert main(["replay", str(folder), "--calibrate", str(folder / "run1.csv"), "--json", "--out", str(out)]) == 0
    rows = json.loads(capsys.readouterr().out)
    # its own calibration log is quiet, the block still alarms (one log is no calibration for the
    # other's healthy joints: its largest peaks are one run's)
    assert rows[1]["isolated"] == [] and 2 in rows[0]["isolated"]
    saved = io.load_params(out / "params.json")
    expected = data.calibrate_on_recordings(data.load_recordings([folder / "run1.csv"], dt=0.001), jaxfdi.default_params())
    np.testing.assert_array_equal(saved.detector.threshold, expected.detector.threshold)
    assert not np.allclose(saved.detector.threshold, jaxfdi.default_params().detector.threshold)
    assert json.loads((out / "replay.json").read_text())["calibrated_on"] == [str(folder / "run1.csv")]
    assert main(["replay", str(folder / "run1.csv"), "--calibrate", str(folder / "run1.csv")]) == 0
    assert "from 1 fault-free path(s)" in capsys.readouterr().out
    # a log labelled faulty is no calibration log
    assert main(["replay", str(folder), "--calibrate", str(folder / "run0.csv")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "faulty" in err and "Traceback" not in err
