"""experiments/gain_tuning.py end to end at a tiny size: the gradient, random and grid studies,
the shared calibration and the held-out table run, and a run stopped by SIGTERM keeps its
finished steps, exits 143, says how to continue and, resumed, reads them back instead of
running them again; a folder that cannot be written is refused before any work. Its numbers at this size mean nothing; the full study's are in docs/tuning.md."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

from helpers import signal_after_line

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = str(ROOT / "experiments" / "gain_tuning.py")
TINY = [
    "--iterations",
    "2",
    "--batch-size",
    "8",
    "--search-batch",
    "8",
    "--heldout",
    "8",
    "--calibration-runs",
    "64",
    "--recalibrate-runs",
    "64",
    "--false-alarm-rate",
    "0.1",
    "--steps",
    "300",
    "--studies",
    "A",
]


def test_the_gain_tuning_study_stops_between_steps_and_resumes(tmp_path):
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAXFDI_CACHE=str(tmp_path / "xla"))
    (tmp_path / "a_file").write_text("")
    refused = subprocess.run([sys.executable, SCRIPT, *TINY, "--out", str(tmp_path / "a_file" / "out")], capture_output=True, text=True, env=env, timeout=300)
    assert refused.returncode == 2 and "error: the steps folder" in refused.stderr and "is not writable" in refused.stderr  # before any work
    cmd = [sys.executable, SCRIPT, *TINY, "--out", str(tmp_path / "out")]
    status, out, err = signal_after_line(cmd, "study A: gradient", signal.SIGTERM, env, timeout=600)  # the tuning step is kept
    assert status == 143, err[-3000:]
    assert "SIGTERM: stopping after the current step" in err
    assert f"continue with: python experiments/gain_tuning.py {' '.join(TINY)} --out {tmp_path / 'out'} --resume" in out
    steps = tmp_path / "out" / "steps"
    first = {p.name: p.read_bytes() for p in steps.glob("*.npz")}
    assert "tune_A.npz" in first and "cal_A_grid.npz" not in first and not (tmp_path / "out" / "results.json").exists()
    assert not (tmp_path / "out" / "checkpoints" / "tune_A.npz").exists()  # the finished step holds the tuning run
    done = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, env=env, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert {n: (steps / n).read_bytes() for n in first} == first  # read back, not run again
    assert {p.stem for p in steps.glob("*.npz")} == {"tune_A", "random_A", "grid_A", "cal_start", "cal_A_tuned", "cal_A_random", "cal_A_grid"}
    result = json.loads((tmp_path / "out" / "results.json").read_text())
    tuned = result["studies"]["A"]["tuned"]
    assert tuned["iterations"] == 2 and tuned["scenario_steps"] > 0 and result["studies"]["A"]["candidates_per_baseline"] >= 1
    assert set(result["rows"]) >= {"A: tuned (gradient), calibrated h", "A: random search, calibrated h", "A: grid search, calibrated h"}
    assert set(json.loads((tmp_path / "out" / "paired.json").read_text())) == {"A"}
