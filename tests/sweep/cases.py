"""Sweep configs, the writer and hand-made per-scenario results shared by the sweep tests."""

from pathlib import Path

import numpy as np

from jaxfdi import sweep as sw

# 2 fault matrices x 3 onsets x 8 samples = 48 scenarios in 3 chunks of 16 (last one full
# here; SMALL_ODD below has a short last chunk)
SMALL = """
[sweep]
name = "small"
seed = 7
samples = 8
steps = 700
chunk_size = 16

[scenario]
fault = [[0, 1, 0], [1, 0, 1]]
duration = {low = 0.3, high = 0.5}
move_start = 0.05
onset = [0.1, 0.2, 0.3]
mismatch = {low = 0.0, high = 0.1}
encoder_noise = 3e-4

[[plot]]
x = "onset"
group = "fault"
y = ["delay_mean_ms", "false_alarm_rate"]
file = "small.png"
"""
SMALL_ODD = SMALL.replace("samples = 8", "samples = 7")  # 42 scenarios: chunks of 16, 16, 10


def write(tmp_path, text, name="cfg.toml"):
    p = Path(tmp_path) / name
    p.write_text(text)
    return p


HAND = dict(sweep=dict(name="hand", samples=3, steps=100, chunk_size=6), scenario=dict(fault=[[0, 1, 0], [1, 0, 0]], onset=[0.02, 0.05]))


def spec_of():
    return sw.load_sweep(HAND)  # 2 faults x 2 onsets = 4 cells x 3 samples


def hand_results(spec, supervisor=False, diagnosis=False):
    """Per-scenario columns of 12 runs, row i in cell i % 4, with a chosen mix of outcomes."""
    rng = np.random.default_rng(0)
    n = spec.n_scenarios
    res = dict(
        cell=np.arange(n) % spec.n_cells,
        faulty=np.ones(n, bool),
        undetectable=np.arange(n) == 7,
        marginal=np.arange(n) == 5,
        detected=np.array([1, 1, 0, 1, 1, 1, 1, 0, 1, 0, 1, 1], bool),
        detection_delay=rng.uniform(0.01, 0.05, n).astype(np.float32),
        isolation_correct=np.array([1, 0, 0, 1, 1, 1, 0, 0, 1, 0, 1, 1], bool),
        isolation_delay=rng.uniform(0.02, 0.06, n).astype(np.float32),
        false_alarm=np.arange(n) == 3,
        missed=np.arange(n) == 2,
        final_tip_error=rng.uniform(0, 0.01, n),
        target_reachable=np.arange(n) != 11,
    )
    if supervisor:
        res.update(
            alarm_unreachable=np.arange(n) % 5 == 0,
            replanned=np.arange(n) % 2 == 0,
            alarm_correct=np.ones(n, bool),
            optimal_tip_error=np.where(np.arange(n) == 4, np.nan, rng.uniform(0, 0.01, n)),
            excess_error=rng.uniform(0, 1e-3, n),
        )
    if diagnosis:
        res.update(
            true_class=np.array([2, 2, 1, 1] * 3),
            diagnosis=np.array([2, 9, 1, 0, 2, 2, 1, 1, 9, 2, 1, 1]),
            diagnosis_time=rng.uniform(0.05, 0.2, n).astype(np.float32),
        )
        res["diagnosis_correct"] = res["diagnosis"] == res["true_class"]
    return res
