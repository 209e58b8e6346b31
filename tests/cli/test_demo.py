"""`jaxfdi demo` as a user runs it (small sizes), its error handling, and no silent overwrite."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxfdi.cli import main


def _strict_json(text):
    """json.loads that refuses NaN / Infinity (not JSON; a program reading the file chokes)."""

    def refuse(name):
        raise ValueError(f"invalid JSON constant {name}")

    return json.loads(text, parse_constant=refuse)


def test_demo_writes_tables_results_and_plots(tmp_path, capsys, monkeypatch):
    from jaxfdi.viz import demo as viz_demo

    figures, save = {}, viz_demo.save_figure

    def spy(fig, path):  # what each figure shows, read before it is written
        figures[Path(path).name] = [(ax.get_xlabel(), ax.get_ylabel(), [np.asarray(line.get_ydata(), float) for line in ax.get_lines()]) for ax in fig.axes]
        return save(fig, path)

    monkeypatch.setattr(viz_demo, "save_figure", spy)
    out = tmp_path / "demo"
    assert main(["demo", "--scenarios", "48", "--steps", "1500", "--chunks", "2", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "Fault detection and isolation" in text and "Fault-tolerant positioning" in text
    summary = _strict_json((out / "summary.json").read_text())  # valid JSON: empty cells are null
    labels = [r["fault"] for r in summary["fdi"]]
    assert labels == ["none", "J1", "J2", "J1+J2", "J3", "J1+J3", "J2+J3", "J1+J2+J3"]
    assert all(r["n"] == 6 for r in summary["fdi"])
    assert summary["fdi"][0]["false_alarm_rate"] == 0.0
    assert summary["fdi"][0]["detection_rate"] is None and summary["fdi"][0]["delay_mean_ms"] is None
    assert np.mean([r["detection_rate"] for r in summary["fdi"][1:]]) > 0.8
    assert len(summary["supervisor"]) == 7
    m = np.load(out / "metrics_supervised.npz")
    assert m["final_tip_error"].shape == (48,) and np.all(np.isfinite(m["optimal_tip_error"]))
    for png in ("cases.png", "delay_histograms.png", "tip_paths.png"):
        assert (out / png).stat().st_size > 20_000

    # supervised table: faulty runs, isolated (the outcome denominator) and false alarms per row
    faulty = m["faulty"] & (m["fault"].max(-1) > 0)
    for row in summary["supervisor"]:
        assert {"n_faulty", "n_isolated", "false_alarms", "false_alarms_after_replan"} <= set(row)
        assert row["n_isolated"] <= row["n_faulty"] and row["false_alarms_after_replan"] <= row["false_alarms"]
    totals = summary["supervisor_totals"]
    assert totals["n_faulty"] == int(faulty.sum()) == sum(r["n_faulty"] for r in summary["supervisor"])
    assert totals["n_isolated"] == int((m["detected"] & m["isolation_correct"]).sum())
    assert totals["false_alarms"] == int((faulty & m["false_alarm"]).sum())
    line = (
        f"supervised: {totals['n_faulty']} faulty runs, {totals['n_isolated']} isolated (denominator of the outcome columns), "
        f"{totals['false_alarms']} false alarms ({totals['false_alarms_after_replan']} on healthy joints after a re-plan)"
    )
    assert line in text
    header = next(ln for ln in text.splitlines() if ln.startswith("fault") and "excess<=1mm" in ln).split()
    assert header[:5] == ["fault", "faulty", "isolated", "false", "alarms"] and "excess<=1mm" in header

    # summary.txt is the console report: headings, tables and summary lines
    report_txt = (out / "summary.txt").read_text()
    for needed in (
        "Fault detection and isolation (supervisor off):",
        "Fault-tolerant positioning (supervisor on)",
        "false alarms: ",
        line,
        "excess error <= 1 mm in ",
    ):
        assert needed in report_txt
    assert [ln for ln in report_txt.splitlines() if ln.strip()] == [ln for ln in text.splitlines() if ln.strip() and not ln.startswith("results and plots in")]

    # cases.png: joint angles in rad (set points inside the limits [0, pi/2]), axes with units
    # a grid of 8 cases, 4 per row group: angle panels (rows 0, 2) over x_c1 panels (rows 1, 3)
    panels = figures["cases.png"]
    assert len(panels) == 16
    top, bottom = panels[0], panels[12]
    assert top[1].startswith("joint angle (rad)") and bottom[1].startswith("corrective control") and "(V)" in bottom[1]
    assert bottom[0] == "time (s)"
    angles = np.concatenate([np.concatenate(ys) for _, _, ys in panels[0:4] + panels[8:12]])
    angles = angles[np.isfinite(angles) & (np.abs(angles) < 1e3)]
    assert angles.min() > -0.2 and angles.max() < np.pi / 2 + 0.2


@pytest.mark.filterwarnings("ignore:jaxfdi.configure_cpu")  # in-process after the test above started JAX
def test_demo_short_horizon_says_why_rows_are_empty(tmp_path, capsys):
    out = tmp_path / "short"
    assert main(["demo", "--scenarios", "64", "--steps", "200", "--chunks", "1", "--no-plots", "--no-supervisor", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    onset, fault = np.load(out / "metrics.npz")["onset"], np.load(out / "metrics.npz")["fault"]
    j1 = (fault == [1, 0, 0]).all(-1)
    assert onset[j1].min() > 0.2  # this batch: no J1 onset inside the 0.2 s horizon
    note = f"J1: no onset inside the 0.20 s horizon (onsets {onset[j1].min():.2f}-{onset[j1].max():.2f} s): nothing to detect"
    assert "note: " + note in text
    assert "note: " + note in (out / "summary.txt").read_text()
    summary = _strict_json((out / "summary.json").read_text())
    assert note in summary["notes"]
    assert all(r["detection_rate"] is None for r in summary["fdi"] if r["fault"] == "J1")


def test_demo_bad_input_exits_2_without_traceback(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "jaxfdi.cli", "demo", "--scenarios", "0", "--out", str(tmp_path)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip() == "error: --scenarios must be >= 1, got 0"
    proc = subprocess.run([sys.executable, "-m", "jaxfdi.cli", "demo", "--params", str(tmp_path / "missing.json")], capture_output=True, text=True)
    assert proc.returncode == 2 and "error: params file" in proc.stderr and "Traceback" not in proc.stderr


def test_demo_does_not_overwrite_earlier_results_without_force(tmp_path, capsys):
    out = tmp_path / "demo"
    argv = ["demo", "--scenarios", "8", "--steps", "100", "--chunks", "1", "--no-plots", "--no-supervisor", "--out", str(out)]
    assert main(argv) == 0
    before = (out / "summary.json").read_bytes()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "already holds demo results" in err and "--force" in err
    assert (out / "summary.json").read_bytes() == before  # untouched
    assert main([*argv, "--force", "--seed", "3"]) == 0
    assert (out / "summary.json").read_bytes() != before
