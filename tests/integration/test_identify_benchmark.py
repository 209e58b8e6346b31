"""benchmarks/identify.py end to end at a tiny size (``--quick``): every method runs on the servo
and rigid-arm fits within the equal budget of model evaluations, and the record holds what
docs/recordings.md reports. Its numbers at this size mean little; the full run's are in
benchmarks/results/identify.json."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_the_identification_benchmark_runs_at_a_tiny_size(tmp_path):
    out = tmp_path / "identify.json"
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "identify.py"), "--quick", "--out", str(out)], capture_output=True, text=True, env=env, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(out.read_text())
    assert result["quick"] and result["cpu"] and "load_average" in result
    for plant, methods in (
        ("servo", ("lbfgs", "levenberg_marquardt", "least_squares", "cmaes", "cmaes_2x")),
        ("rigid", ("lbfgs", "levenberg_marquardt", "cmaes", "cmaes_2x")),
    ):
        r = result[plant]
        assert set(methods) <= set(r), r
        budget = r["budget"]
        assert 0 < r["lbfgs"]["evals"] == budget and r["cmaes"]["evals"] <= budget and r["cmaes_2x"]["evals"] <= 2 * budget
        assert all(r[m]["seconds"] > 0 and r[m]["validation"] > 0 for m in methods)
        assert r["levenberg_marquardt"]["evals"] <= 4000 and r["levenberg_marquardt"]["validation"] > 0
        for m in ("lbfgs", "levenberg_marquardt"):
            # 0: never reached CMA-ES's error (at this size CMA-ES can overfit less, on rigid)
            assert r[f"{m}_speedup_to_cmaes_error"] >= 0 and r[f"{m}_seconds_to_target"] > 0
            reach = r["cmaes_2x_seconds_to_target"]  # null: CMA-ES never reached the target (inf)
            assert r[f"cmaes_time_ratio_to_{m}"] == (None if reach is None else reach / r[f"{m}_seconds_to_target"])
    servo = result["servo"]
    assert servo["least_squares"]["evals"] <= servo["budget"]
    # at the equal budget the gradient fit is the better one on the servos (parameters and validation)
    assert servo["lbfgs"]["parameter_error"] < servo["cmaes"]["parameter_error"] and servo["lbfgs"]["validation"] < servo["cmaes"]["validation"]
    assert "servo lbfgs" in proc.stdout and "reaches the validation error of CMA-ES" in proc.stdout
