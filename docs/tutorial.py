"""A study with jaxfdi, end to end: build scenarios, simulate, read the metrics, look at the
residuals, tune the gains, sweep a factor, and let the supervisor tolerate the faults.

Run it as a script (the test suite does, so it cannot rot):

    python docs/tutorial.py --out tutorial_out

The sizes are small so it finishes in about a minute on 2 cores; every step says what to change
for a real study. Read it top to bottom: the comments are the tutorial.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import numpy as np

import jaxfdi
from jaxfdi import io, report, tuning
from jaxfdi import sweep as sw
from jaxfdi.viz.figures import new_figure, save_figure

STEPS = 1500  # 1.5 s at Ts = 1 ms; one horizon for every run, so programs compile once


def build_scenarios():
    # 1. Scenarios. A Scenario is one arm/observer pair: start and goal angles (rad), the fault
    # matrix diagonal k (1 = blocked) and its onset (s), the real joints' mismatch, the noise.
    # sample_scenarios draws a batch that cycles through every fault matrix (2**3 = 8 here);
    # use thousands for a study (the demo uses 4096).
    batch = jaxfdi.sample_scenarios(256, seed=1, duration_range=(0.6, 1.0), onset_range=(0.1, 0.5))
    # make_scenarios sets every field by hand, here joint 2 blocking at t = 0.5 s during a move
    one = jaxfdi.make_scenarios([0.1, 0.2, 0.3], [1.2, 1.0, 0.4], move_duration=1.0, fault=[0, 1, 0], onset=0.5, seed=7)
    return batch, one


def simulate_and_read(batch):
    # 2. Simulate. One jit-compiled vmap over a lax.scan; the metrics are streamed, so memory
    # does not grow with the horizon. docs/metrics.md defines every field and its denominator.
    m = jaxfdi.simulate(batch, n_steps=STEPS)
    print(report.format_table(report.summary_by_fault(m, batch.fault)))
    faulty = np.asarray(m.faulty)
    print(f"detected {int(np.sum(m.detected))} of {int(faulty.sum())} faulty runs; false alarms in {int(np.sum(m.false_alarm))} of {len(faulty)} runs")
    return m


def look_at_residuals(one, out: Path) -> Path:
    # 3. Residuals. record=True also returns the Trajectory: here the corrective control x_c1
    # of each joint, the signal the detector watches, against its threshold h.
    params = jaxfdi.default_params()
    m, traj = jaxfdi.simulate(one, n_steps=STEPS, record=True)
    fig, ax = new_figure(figsize=(7, 3.2))
    t = np.asarray(traj.t)
    for j in range(3):
        ax.plot(t, np.asarray(traj.x_c1)[:, j], lw=1, label=f"x_c1, joint {j + 1}")
        ax.axhline(float(params.detector.threshold[j]), ls="--", lw=0.6, color=f"C{j}")
    ax.axvline(0.5, color="grey", lw=0.8, label="onset")
    ax.set(xlabel="t (s)", ylabel="V", title=f"joint 2 blocked at 0.5 s: alarm after {float(m.detection_delay) * 1e3:.1f} ms")
    ax.legend(fontsize=7)
    return save_figure(fig, out / "residuals.png")


def tune_gains(out: Path):
    # 4. Tuning. Gradients through a smooth surrogate of the simulator tune K_R, K_I and the
    # adaptive-threshold gain a at a fixed false-alarm rate. A real run: iterations=400,
    # batch_size=512, calibration_runs=65536 (about 7 minutes; `jaxfdi tune` does exactly that).
    config = tuning.TuneConfig(iterations=4, batch_size=32, n_steps=STEPS, calibration_runs=0, recalibrate_every=0)
    result = jaxfdi.tune(config=config, progress=lambda done, total, info: print(f"  tune step {done}/{total}: {info}"))
    io.save_params(out / "tuned.json", result.params, history=result.history)
    # judge gains only on held-out runs with the hard alarm rule
    faulty, free = tuning.evaluation_batches(64, 64, seed=3)
    for name, p in (("default", jaxfdi.default_params()), ("tuned (4 steps)", result.params)):
        s = tuning.hard_statistics(jaxfdi.simulate(faulty, params=p, n_steps=STEPS), jaxfdi.simulate(free, params=p, n_steps=STEPS))
        print(f"  {name}: isolation delay {s['isolation_delay_mean_ms']:.1f} ms, false alarms {s['false_alarms_fault_free']}/{s['n_fault_free']}")
    return result


def sweep_onset(out: Path):
    # 5. Sweeps. A grid of factors, in chunks that resume after a kill; here the fault onset as
    # a fraction of the move, for two single-joint faults. The same dict as a TOML file runs
    # with `jaxfdi sweep FILE --out DIR` (README, "Parameter sweeps").
    spec = sw.load_sweep(
        dict(
            sweep=dict(name="tutorial", samples=16, steps=STEPS, chunk_size=64),
            scenario=dict(fault=dict(values=[[1, 0, 0], [0, 0, 1]]), onset_fraction=[0.2, 0.5, 0.8], duration=0.8),
        )
    )
    sw.run_sweep(spec, out / "sweep")
    merged = sw.merge(spec, out / "sweep")
    cells = io.load_csv(out / "sweep" / "cells.csv")
    for i in range(len(cells["cell"])):
        print(f"  {cells['fault_label'][i]:4s} onset at {cells['onset_fraction'][i]:.1f} of the move: detection delay {cells['delay_mean_ms'][i]:.1f} ms")
    return merged


def supervise(batch):
    # 6. Tolerance. With the supervisor the arm re-plans the healthy joints to the target, or
    # raises "can't reach the final position" and goes to the nearest reachable point.
    faulty = jax.tree_util.tree_map(lambda x: np.asarray(x)[np.any(np.asarray(batch.fault) > 0, axis=-1)], batch)
    m = jaxfdi.simulate(faulty, n_steps=STEPS, supervisor=True)
    print(report.format_table(report.outcome_by_fault(m, faulty.fault, plain_metrics=jaxfdi.simulate(faulty, n_steps=STEPS)), report.OUTCOME_COLUMNS))
    return m


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("tutorial_out"))
    args = ap.parse_args()
    jaxfdi.configure_cpu()
    out = io.writable_folder(args.out, "--out")
    batch, one = build_scenarios()
    print("1-2. simulate a batch:")
    simulate_and_read(batch)
    print(f"3. residuals of one case: {look_at_residuals(one, out)}")
    print("4. tune the gains:")
    tune_gains(out)
    print("5. sweep the onset:")
    sweep_onset(out)
    print("6. supervise the faulty runs:")
    supervise(batch)
    print(f"done; files in {out}/")


if __name__ == "__main__":
    main()
