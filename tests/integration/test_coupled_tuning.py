"""experiments/coupled_tuning.py end to end at a tiny size (``--quick``): every optimizer runs on
the coupled arm's objective, every result is calibrated and evaluated on the held-out batches
(plain and supervised), and the shipped params file format loads, so the study cannot rot.
Its numbers at this size mean nothing; the full study's are in the README. A run stopped by
SIGINT keeps its finished steps, exits 130 and says how to continue; resumed, it ends with the
results of the run never stopped."""

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import signal_after_line

import jaxfdi

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "experiments"))
import coupled_tuning  # noqa: E402

SCRIPT = str(ROOT / "experiments" / "coupled_tuning.py")


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """The quick study run once, uninterrupted: ``(its folder, the environment)``; the compiled
    programs kept in a cache folder of the module, which the resumed runs read back."""
    root = tmp_path_factory.mktemp("coupled_tuning")
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAXFDI_CACHE=str(root / "xla"))
    proc = subprocess.run([sys.executable, SCRIPT, "--quick", "--out", str(root / "a")], capture_output=True, text=True, env=env, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return root, env


def test_the_coupled_tuning_study_runs_at_a_tiny_size(study):
    tmp_path = study[0] / "a"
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


def without_seconds(obj):
    if isinstance(obj, dict):
        return {k: without_seconds(v) for k, v in obj.items() if k != "seconds"}
    if isinstance(obj, list):
        return [without_seconds(v) for v in obj]
    return obj


def test_a_stopped_study_resumes_to_the_results_of_the_run_never_stopped(study):
    root, env = study
    a, b = root / "a", root / "b"
    (b / "steps").mkdir(parents=True)
    kept = sorted(p.name for p in (a / "steps").iterdir())
    assert {"identity.json", "defaults.npz", "cost_24.npz", "gap.npz", "checks.npz"} <= set(kept) and len(kept) == 5 + len(coupled_tuning.METHODS)
    lost = {"row_24_2_tpe_fresh.npz", "gap.npz", "checks.npz"}  # as if killed during the last row
    for name in set(kept) - lost:
        shutil.copy(a / "steps" / name, b / "steps" / name)
    cmd = [sys.executable, SCRIPT, "--quick", "--out", str(b)]
    refused = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert (
        refused.returncode == 2
        and "error: the steps folder" in refused.stderr
        and "holds 10 finished steps of this run; resume them, or remove the folder" in refused.stderr
    )
    # SIGINT once the finished steps are read: the run stops before its next unfinished step
    status, out, err = signal_after_line([*cmd, "--resume"], "study 24:", signal.SIGINT, env)
    assert status == 130, err[-3000:]
    assert "SIGINT: stopping after the current step" in err
    assert f"continue with: python experiments/coupled_tuning.py --quick --out {b} --resume" in out
    assert not (b / "results.json").exists() and not (b / "steps" / "checks.npz").exists()
    assert not list((b / "steps").glob(".*.tmp")) and not (b / "steps" / ".lock").exists()
    done = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, env=env, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert sorted(p.name for p in (b / "steps").iterdir()) == kept
    for name in ("results.json", "checks.json", "gap.json", "defaults.json"):  # the rows' seconds are kept steps: equal too
        assert without_seconds(json.loads((b / name).read_text())) == without_seconds(json.loads((a / name).read_text())), name
    assert (b / "tuned_params.json").read_bytes() == (a / "tuned_params.json").read_bytes()
