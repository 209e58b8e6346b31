"""`jaxfdi demo` as a user runs it (small sizes), and its error handling."""

import json
import subprocess
import sys

import numpy as np

from jaxfdi.cli import main


def test_demo_writes_tables_results_and_plots(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--scenarios", "48", "--steps", "1500", "--chunks", "2", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "Fault detection and isolation" in text and "Fault-tolerant positioning" in text
    summary = json.loads((out / "summary.json").read_text())
    labels = [r["fault"] for r in summary["fdi"]]
    assert labels == ["none", "J1", "J2", "J1+J2", "J3", "J1+J3", "J2+J3", "J1+J2+J3"]
    assert all(r["n"] == 6 for r in summary["fdi"])
    assert summary["fdi"][0]["false_alarm_rate"] == 0.0
    assert np.nanmean([r["detection_rate"] for r in summary["fdi"][1:]]) > 0.8
    assert len(summary["supervisor"]) == 7
    m = np.load(out / "metrics_supervised.npz")
    assert m["final_tip_error"].shape == (48,) and np.all(np.isfinite(m["optimal_tip_error"]))
    for png in ("cases.png", "delay_histograms.png", "tip_paths.png"):
        assert (out / png).stat().st_size > 20_000
    assert (out / "summary.txt").read_text().startswith("fault")


def test_demo_bad_input_exits_2_without_traceback(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "jaxfdi.cli", "demo", "--scenarios", "0", "--out", str(tmp_path)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip() == "error: --scenarios must be >= 1, got 0"
    proc = subprocess.run([sys.executable, "-m", "jaxfdi.cli", "demo", "--params", str(tmp_path / "missing.json")], capture_output=True, text=True)
    assert proc.returncode == 2 and "error: params file" in proc.stderr and "Traceback" not in proc.stderr
