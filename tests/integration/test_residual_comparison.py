"""experiments/residual_comparison.py end to end at a tiny size, one generator (parity): the
calibrations, the tuning run and both comparisons run and write their tables, figures and
tuned params. A run stopped by SIGTERM keeps its finished steps, exits 143 and says how to
continue; resumed, it ends with the results of the run never stopped (all but the measured
times). Bad options and an earlier run's folder are refused before any work (exit 2). Its
numbers at this size mean nothing; the full study's are in docs/residuals.md."""

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import signal_after_line

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "experiments"))
import residual_comparison  # noqa: E402

SCRIPT = str(ROOT / "experiments" / "residual_comparison.py")
# 8 + 8 runs of 0.2 s, calibrations resolving 5 % false alarms, 1 s of tuning
TINY = (
    "--generators parity --scenarios 8 --steps 200 --calibration-runs 200 --recalibrate-runs 200 "
    "--rigid-calibration-runs 100 --false-alarm-rate 0.05 --rigid-false-alarm-rate 0.05 --tune-budget 1"
).split()
TIMES = ("seconds", "ns_per_step", "cost_vs_observer")  # wall-clock measurements: the only parts a rerun may change


def without_times(obj):
    if isinstance(obj, dict):
        return {k: without_times(v) for k, v in obj.items() if k not in TIMES}
    if isinstance(obj, list):
        return [without_times(v) for v in obj]
    return obj


def test_the_residual_comparison_runs_stops_between_steps_and_resumes_to_the_same_results(tmp_path, capsys):
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAXFDI_CACHE=str(tmp_path / "xla"))
    a, b = tmp_path / "a", tmp_path / "b"
    with pytest.raises(SystemExit) as bad:  # checked before JAX is set up: in this process
        residual_comparison.main([*TINY, "--calibration-runs", "50", "--out", str(a)])
    assert bad.value.code == 2 and "--calibration-runs must be at least 59 for a false-alarm rate of 0.05, got 50" in capsys.readouterr().err and not a.exists()
    first = subprocess.run([sys.executable, SCRIPT, *TINY, "--out", str(a)], capture_output=True, text=True, env=env, timeout=600)
    assert first.returncode == 0, first.stderr[-3000:]
    kept = sorted(p.name for p in (a / "steps").iterdir())
    # the parity defaults and the parity tuned, on the servo model: two coupled-arm calibrations
    assert kept == ["identity.json", "rigid.npz", "rigid_threshold_0.npz", "rigid_threshold_1.npz", "servo.npz", "thresholds_parity.npz", "tune_parity.npz"]
    result = json.loads((a / "results.json").read_text())
    assert set(result["servo"]["candidates"]) == {"parity, default", "parity, tuned"}
    assert set(result["rigid"]["candidates"]) == {"parity (servo model)", "parity tuned on the servos (servo model)"}
    assert result["tuning"]["parity"]["iterations"] >= 1 and result["rigid"]["false_alarm_rate_target"] == 0.05
    assert "| parity, tuned |" in (a / "table.md").read_text() and (a / "servo.png").stat().st_size > 0 and (a / "rigid.png").stat().st_size > 0

    # killed after the tuning: the comparisons and coupled-arm calibrations are lost
    (b / "steps").mkdir(parents=True)
    for name in ("identity.json", "thresholds_parity.npz", "tune_parity.npz"):
        shutil.copy(a / "steps" / name, b / "steps" / name)
    cmd = [sys.executable, SCRIPT, *TINY, "--out", str(b)]
    refused = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert refused.returncode == 2 and "holds 2 finished steps of this run; resume them, or remove the folder" in refused.stderr
    status, out, err = signal_after_line([*cmd, "--resume"], "on the decoupled servos", signal.SIGTERM, env)  # the servo comparison has begun
    assert status == 143, err[-3000:]
    assert "SIGTERM: stopping after the current step" in err
    assert f"continue with: python experiments/residual_comparison.py {' '.join(TINY)} --out {b} --resume" in out
    assert sorted(p.name for p in (b / "steps").iterdir()) == ["identity.json", "servo.npz", "thresholds_parity.npz", "tune_parity.npz"]
    assert not (b / "results.json").exists()
    done = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert sorted(p.name for p in (b / "steps").iterdir()) == kept
    assert without_times(json.loads((b / "results.json").read_text())) == without_times(result)
    assert (b / "tuned_parity.json").read_bytes() == (a / "tuned_parity.json").read_bytes()
