"""experiments/coupled_tuning.py end to end at a tiny size (``--quick``): every optimizer runs on
the coupled arm's objective, every result is calibrated and evaluated on the held-out batches
(plain and supervised), and the shipped params file format loads, so the study cannot rot.
Its numbers at this size mean nothing; the full study's are in the README."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import jaxfdi

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "experiments"))
import coupled_tuning  # noqa: E402


def test_the_coupled_tuning_study_runs_at_a_tiny_size(tmp_path):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    proc = subprocess.run(
        [sys.executable, str(ROOT / "experiments" / "coupled_tuning.py"), "--quick", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        env=env,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((tmp_path / "results.json").read_text())
    rows = result["rows"]
    assert [(r["method"], r["protocol"]) for r in rows] == list(coupled_tuning.METHODS)  # one budget: the largest
    for r in rows:
        assert r["evaluations"] >= 1 and r["budget_spent"] > 0 and r["scenario_steps"] > 0
        assert 0.0 <= r["stats"]["isolated_all"] <= 1.0 and r["stats"]["n_fault_free"] == 8
        assert "mean_ms" in r["paired_vs_gradient"]
        assert set(coupled_tuning.ROW_COLUMNS) <= set(r) | set(r["stats"])  # what docs/metrics.md documents
    by = {(r["method"], r["protocol"]): r for r in rows}
    # Adam is charged its measured cost: fewer evaluations than the budget
    assert by["gradient", "one pool"]["evaluations"] <= by["random", "one pool"]["evaluations"]
    # a fresh-pool method's first evaluation is on the objective's own pool: the grid's one
    # point is the defaults, where Adam starts, so both see the same value (float32 programs)
    assert by["gradient", "fresh"]["history"][0] == pytest.approx(by["grid", "one pool"]["objective_ms"], rel=1e-4)
    tuned = jaxfdi.io.load_params(tmp_path / "tuned_params.json")
    assert isinstance(tuned.generator, jaxfdi.residuals.TorqueSettings)
    table = (tmp_path / "table.md").read_text()
    assert "| 24 | 2 | gradient | fresh |" in table and "| - | 0 | defaults |" in table
    checks = json.loads((tmp_path / "checks.json").read_text())
    assert checks["control"]["protocol"] == "fresh per generation" and checks["control"]["evaluations"] >= 1
    assert "mean_ms" in checks["control"]["paired_vs_gradient"]
    assert {f["runs"] for f in checks["second_fault_free"].values()} == {8}
    start = json.loads((tmp_path / "defaults.json").read_text())
    assert start["method"] == "defaults" and start["stats"]["n_fault_free"] == 8
