"""benchmarks/bench_replay.py end to end at a tiny size (``--quick``): both generators replay,
simulate and load, and the record holds what docs/recordings.md reports. Its numbers at this size
mean little; the full run's are in benchmarks/results/replay.json."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_the_replay_benchmark_runs_at_a_tiny_size(tmp_path):
    out = tmp_path / "replay.json"
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bench_replay.py"), "--quick", "--out", str(out)], capture_output=True, text=True, env=env, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(out.read_text())
    assert result["quick"] and result["cpu"] and result["recordings"] == 8
    assert [(r["generator"], r["plant"]) for r in result["runs"]] == [("observer", "servo"), ("torque", "rigid")]
    for r in result["runs"]:
        assert r["replay_s"] > 0 and r["simulate_s"] > 0 and r["csv_load_s"] > 0
        assert r["recordings_per_s"] == 8 / r["replay_s"] and r["samples_per_s"] == 8 * 500 / r["replay_s"]
        assert r["devices"] == len(os.sched_getaffinity(0)) and r["speedup_vs_one_device"] == r["one_device_s"] / r["replay_s"]
