"""experiments/identify_and_detect.py end to end at a tiny size (``--quick``): MuJoCo recordings,
the identification, the calibrated thresholds, the offline FDI and diagnosis, and the outputs
(``results.json``, ``table.md``, ``params.json``, the figure), so the study cannot rot. Its numbers at this size
mean nothing; the full study's are in ``experiments/results/identify_and_detect/``."""

import dataclasses
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

import jaxfdi

pytest.importorskip("mujoco")

ROOT = Path(__file__).resolve().parents[2]
GAINS = ROOT / "experiments" / "results" / "coupled_tuning" / "tuned_params.json"
SCRIPT = (sys.executable, str(ROOT / "experiments" / "identify_and_detect.py"))
sys.path.insert(0, str(ROOT / "experiments"))
from identify_and_detect import SEEDS  # noqa: E402


def test_the_identify_and_detect_study_runs_at_a_tiny_size(tmp_path):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    proc = subprocess.run(
        # with the coupled study's tuned numbers on the identified model (the defaults' path differs
        # only there), the smoothing and the command gain replaced, on fresh seeds
        [*SCRIPT, "--quick", "--out", str(tmp_path), "--gains", str(GAINS), "--smoothing", "0.95", "--effort-gain", "0.05", "--seed-offset", "1000"],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((tmp_path / "results.json").read_text())
    assert result["quick"] is True and result["seeds"] == {k: v + 1000 for k, v in SEEDS.items()} and result["smoothing"] == [np.float32(0.95)] * 3
    ident = result["identification"]
    assert len(ident["torques"]["validation_error_pct"]) == 3 and all(0 < v < 100 for v in ident["torques"]["validation_error_pct"])
    assert ident["torques"]["base_rank"] == 14 and ident["torques"]["unidentifiable"][1] == "m1: no effect"
    assert all(abs(v) < 50 for v in ident["motors"]["k_u_error_pct"])
    thresholds = result["thresholds"]["calibrated"]
    assert len(thresholds) == 3 and all(h > 0 for h in thresholds)
    blocked, free, bias = result["blocked"], result["fault_free"], result["encoder_bias"]
    assert blocked["all"]["n"] == 3 and all(blocked[f"joint{j}"]["n"] == 1 for j in (1, 2, 3))
    assert free["n"] == 3 and bias["n"] == 3 and sum(bias["diagnosis_counts"].values()) == 3
    for share in (
        blocked["all"]["isolated_within"],
        blocked["all"]["diagnosed_actuator"],
        free["no_alarm_share"],
        bias["any_alarm"],
        bias["diagnosed_right_encoder"],
    ):
        assert 0.0 <= share <= 1.0
    sim = result["blocked_in_jaxfdi_simulator"]
    assert sim["all"]["n"] == 3 and 0.0 <= sim["all"]["isolated_within"] <= 1.0
    assert sum(b["n"] for b in blocked["by_setpoint_speed"]) == 3
    assert set(result["met"]) == set(result["targets"])
    params = jaxfdi.io.load_params(tmp_path / "params.json")  # the identified model, the calibrated thresholds
    assert isinstance(params.generator, jaxfdi.residuals.TorqueSettings) and result["gains"] == str(GAINS)
    tuned = jaxfdi.io.load_params(GAINS)
    np.testing.assert_array_equal(params.generator.smoothing, np.full(3, 0.95, np.float32))
    tuned_smoothed = dataclasses.replace(tuned.generator, smoothing=params.generator.smoothing)
    for ours, theirs in zip(jax.tree_util.tree_leaves(params.generator), jax.tree_util.tree_leaves(tuned_smoothed), strict=True):
        np.testing.assert_array_equal(ours, theirs)
    np.testing.assert_array_equal(params.detector.effort_gain, np.full(3, 0.05, np.float32))
    assert params.detector.threshold.tolist() == thresholds
    assert all(math.isfinite(v) and v >= 0 for v in result["seconds"].values())
    table = (tmp_path / "table.md").read_text()
    assert "| blocked: isolated on the right joint alone within 50 ms |" in table and "| fault-free: no alarm |" in table
    png = (tmp_path / "blocked_recording.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_a_smoothing_outside_its_range_is_refused_before_any_recording(tmp_path):
    proc = subprocess.run([*SCRIPT, "--quick", "--out", str(tmp_path / "x"), "--smoothing", "1.2"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "error: --smoothing / --effort-gain: params.generator.smoothing = 1.2 is outside its allowed range [0, 1)" in proc.stderr
    assert not (tmp_path / "x").exists()
