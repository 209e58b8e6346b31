"""Gain tuning experiment: gradient tuning of K_R, K_I, h against the defaults, random search
and grid search at the same wall-clock budget, judged with hard thresholds on held-out runs.

    python experiments/gain_tuning.py [--iterations 400] [--batch-size 512] [--heldout 4096]

1. ``jaxfdi.tuning.tune`` (Adam on the surrogate at the Gumbel thresholds of the target
   false-alarm rate, fresh minibatches, then the empirical calibration of ``h`` on 65536
   fault-free runs); its wall time ``W`` (compilation and calibration included) is the
   budget of the two baselines.
2. Random search (log-uniform, per joint, 9 numbers) and grid search (``n^3`` log grid of
   gains shared by the joints, ``n`` the largest that fits ``W`` at the measured cost of one
   evaluation) on one fixed search batch, scored by ``tuning.hard_score`` (mean isolation
   delay, a failed isolation costing the horizon, any false alarm disqualifies).
3. The four parameter sets on held-out batches (other seeds): ``heldout`` faulty runs over
   the 7 non-zero fault matrices and ``heldout`` noisy fault-free runs. Two more rows, for
   the record and outside the budgets: the default and the grid-search gains with the
   same threshold calibration as the tuned ones (how much of the gain is the calibration).
4. Paired differences: the sets differ by less than the spread of the delays, so the
   per-run difference ``tuned - other`` on the same held-out runs, with a bootstrap interval.

Outputs in ``experiments/results/gain_tuning/``: ``results.json`` (table, radii, budgets,
calibration), ``tuned_params.json`` (``jaxfdi demo --params``), ``table.txt``,
``paired.json``, ``tuning.png``. ``--analyse-only`` redoes the last two from the others;
``--recheck SEED`` scores the saved sets on another held-out batch (``recheck_SEED.json``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jaxfdi

OUT = Path(__file__).resolve().parent / "results" / "gain_tuning"
HELDOUT_SEED = 12345


def run_delays(metrics):
    """Per-run isolation delay in ms, NaN where not correctly isolated or undetectable."""
    import numpy as np

    ok = np.asarray(metrics.isolation_correct) & ~np.asarray(metrics.undetectable)
    return np.where(ok, np.asarray(metrics.isolation_delay) * 1e3, np.nan)


def evaluate(sets: dict, faulty, free, steps: int):
    """Every parameter set of ``sets`` (``{name: SimParams}``; None entries skipped) with hard
    thresholds on the batches ``faulty`` and ``free``: ``(rows, per_fault, delays)``, the
    ``tuning.hard_statistics`` with gains and radii, the per-fault-matrix summary, and the
    per-run delays (``run_delays``)."""
    import jax
    import numpy as np

    from jaxfdi import report, tuning

    rows, per_fault, delays = {}, {}, {}
    for name, p in sets.items():
        if p is None:
            continue
        t0 = time.perf_counter()
        m_f = jax.device_get(jaxfdi.simulate(faulty, params=p, n_steps=steps))
        m_0 = jax.device_get(jaxfdi.simulate(free, params=p, n_steps=steps))
        stats = tuning.hard_statistics(m_f, m_0)
        stats.update(
            k_r=np.asarray(p.observer.k_r).tolist(), k_i=np.asarray(p.observer.k_i).tolist(), threshold=np.asarray(p.detector.threshold).tolist(),
            spectral_radius=np.asarray(jaxfdi.spectral_radius(p.observer, p.dt)).tolist(),
            peak_healthy_stat_fault_free=np.asarray(m_0.peak_healthy_stat).max(0).tolist(),
        )
        rows[name] = stats
        per_fault[name] = report.summary_by_fault(m_f, faulty.fault)
        delays[name] = run_delays(m_f)
        print(f"{name}: evaluated in {time.perf_counter() - t0:.1f} s")
    return rows, per_fault, delays


def table_text(rows: dict) -> str:
    """The held-out table and the gains of every row."""
    import numpy as np

    from jaxfdi import report

    cols = [("isolation_delay_mean_ms", "iso mean ms", "{:.2f}"), ("isolation_delay_p95_ms", "iso p95 ms", "{:.1f}"),
            ("detection_delay_mean_ms", "det mean ms", "{:.1f}"), ("detection_delay_p95_ms", "det p95 ms", "{:.1f}"),
            ("isolation_accuracy", "isolated", "{:.2%}"), ("false_alarms_fault_free", "FA fault-free", "{:d}"),
            ("false_alarm_rate_faulty", "FA faulty", "{:.2%}"), ("missed", "missed", "{:d}")]
    table = report.format_table([dict(fault=name, **s) for name, s in rows.items()], columns=[("fault", "gains", "{}")] + cols)
    gains = "\n".join(f"{name}: K_R {np.round(s['k_r'], 2).tolist()}, K_I {np.round(s['k_i'], 1).tolist()}, h {np.round(s['threshold'], 3).tolist()}, "
                      f"rho {np.round(s['spectral_radius'], 5).tolist()}" for name, s in rows.items())
    return table + "\n\n" + gains + "\n"


def labels_of(scenarios):
    """The fault label of every scenario, (B,) strings."""
    import numpy as np

    from jaxfdi import faults

    return np.array([faults.fault_label(f) for f in np.asarray(scenarios.fault)])


def saved_sets(res: dict) -> dict:
    """The parameter sets of a ``results.json``."""
    from jaxfdi import tuning

    base = jaxfdi.default_params()
    return {name: tuning.with_gains(base, r["k_r"], r["k_i"], r["threshold"]) for name, r in res["rows"].items()}


def analyse(out: Path, history: list, delays: dict, labels) -> None:
    """``tuning.png`` and ``paired.json`` from the per-run delays of every set."""
    import numpy as np

    from jaxfdi import io

    plot(out / "tuning.png", history, {k: d[np.isfinite(d)] for k, d in delays.items()})
    result = paired(delays, labels)
    io.save_json(out / "paired.json", result)
    print(paired_text(result))


def paired(delays: dict, labels, reference: str = "tuned (gradient)") -> dict:
    """``reference - other`` per held-out run (ms), on the runs both isolate correctly: mean
    with a 95 % bootstrap interval (10,000 resamples of runs), the share of runs where the
    reference is faster / slower, and the mean per fault matrix (``labels`` (B,)). The sets
    differ by less than the spread of the delays; pairing on the same runs shows whether the
    difference is real."""
    import numpy as np

    rng = np.random.default_rng(0)
    ref = delays[reference]
    out = {}
    for name, d in delays.items():
        if name == reference:
            continue
        both = np.isfinite(ref) & np.isfinite(d)
        diff = (ref - d)[both]
        boot = diff[rng.integers(0, diff.size, size=(10_000, diff.size))].mean(1)
        out[name] = dict(
            runs=int(both.sum()), mean_difference_ms=float(diff.mean()), ci95_ms=np.percentile(boot, [2.5, 97.5]).tolist(),
            reference_faster=float(np.mean(diff < 0)), reference_slower=float(np.mean(diff > 0)),
            per_fault_ms={lab: float(np.mean((ref - d)[both & (labels == lab)])) for lab in dict.fromkeys(labels)},
        )
    return dict(reference=reference, against=out)


def paired_text(result: dict) -> str:
    ref = result["reference"]
    return "\n".join(f"{ref} - {name}: {r['mean_difference_ms']:+.3f} ms (95 % CI {r['ci95_ms'][0]:+.3f} .. {r['ci95_ms'][1]:+.3f}) over {r['runs']} runs isolated by both; "
                     f"faster on {r['reference_faster']:.1%}, slower on {r['reference_slower']:.1%}" for name, r in result["against"].items())


def plot(path: Path, history: list, delays: dict) -> None:
    """The surrogate and the gains over iterations; the held-out isolation delays per set."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    h = history
    it = [r["iteration"] for r in h]
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
    ax[0].plot(it, [r["delay_ms"] for r in h], color="C1", label="expected isolation delay (ms)")
    ax[0].set_ylim(0, 2 * max(max(r["delay_ms"] for r in h[len(h) // 2:]), 1.0))
    ax[0].set_ylabel("ms")
    active = [r["iteration"] for r in h if r["stability"] > 0]
    ax[0].plot(active, [0.02 * ax[0].get_ylim()[1]] * len(active), "|", color="C2", label="loop-bound penalty active")
    ax[0].set_xlabel("iteration")
    ax[0].set_title(f"surrogate, T {h[0]['temperature']:.2g} -> {h[-1]['temperature']:.2g} V")
    ax[0].legend(fontsize=8)
    for j in range(3):
        ax[1].plot(it, [r["k_r"][j] for r in h], color=f"C{j}", label=f"K_R joint {j + 1}")
        ax[1].plot(it, [r["k_i"][j] / 10 for r in h], color=f"C{j}", ls="--", label=f"K_I/10 joint {j + 1}")
    ax1b = ax[1].twinx()
    for j in range(3):
        ax1b.plot(it, [r["threshold"][j] for r in h], color=f"C{j}", ls=":", lw=0.8)
    ax1b.set_ylabel("h (V), dotted")
    ax[1].set_xlabel("iteration")
    ax[1].set_title("gains (V/rad, V/(rad s)/10) and thresholds")
    ax[1].legend(fontsize=7, ncol=2)
    shown = {k: d for k, d in delays.items() if "calibrated" not in k and d.size}
    every = np.concatenate(list(shown.values()))
    # log bins: the defaults' delays are ~10x the tuned ones
    bins = np.geomspace(max(float(every.min()), 1.0), max(float(np.percentile(every, 99.9)), 20.0), 60)
    for name, d in shown.items():
        ax[2].hist(d, bins=bins, histtype="step", lw=1.5, label=f"{name}: mean {d.mean():.2f} ms")
    ax[2].set_xscale("log")
    ax[2].set_xlabel("isolation delay on held-out runs (ms, log scale)")
    ax[2].set_ylabel("runs")
    ax[2].set_title("hard thresholds, held-out batch")
    ax[2].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=400)
    ap.add_argument("--speed-ratio", type=float, default=1.0, help="0: only rho <= 0.999 (no faster-than-plant bound), for gradient and baselines alike")
    ap.add_argument("--false-alarm-rate", type=float, default=2.5e-4, help="target false alarms per fault-free run of the tuned thresholds")
    ap.add_argument("--batch-size", type=int, default=512)
    ap.add_argument("--search-batch", type=int, default=1024)
    ap.add_argument("--heldout", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--reuse", action="store_true", help="reuse tuned_params.json of an earlier run (its wall time stays the budget) and rerun the rest")
    ap.add_argument("--analyse-only", action="store_true", help="redo tuning.png and paired.json from results.json and tuned_params.json (re-simulates the held-out runs)")
    ap.add_argument("--recheck", type=int, default=None, metavar="SEED",
                    help="score the sets of results.json on another held-out batch (this seed; --heldout faulty and 4x as many fault-free runs) -> recheck_SEED.json")
    a = ap.parse_args()
    jaxfdi.configure_cpu()
    import numpy as np

    from jaxfdi import io, tuning

    if a.analyse_only or a.recheck is not None:
        res = json.loads((a.out / "results.json").read_text())
        seed, n_free = (HELDOUT_SEED, res["heldout"]) if a.recheck is None else (a.recheck, 4 * res["heldout"])
        faulty, free = tuning.evaluation_batches(res["heldout"], n_free, seed=seed)
        rows, per_fault, delays = evaluate(saved_sets(res), faulty, free, res["steps"])
        if a.recheck is None:
            analyse(a.out, json.loads((a.out / "tuned_params.json").read_text())["history"], delays, labels_of(faulty))
            return
        result = paired(delays, labels_of(faulty))
        print(f"\nheld-out seed {seed}: {res['heldout']} faulty + {n_free} fault-free runs\n" + table_text(rows) + "\n" + paired_text(result))
        io.save_json(a.out / f"recheck_{seed}.json", dict(seed=seed, n_faulty=res["heldout"], n_fault_free=n_free, rows=rows, per_fault=per_fault, paired=result))
        return

    base = jaxfdi.default_params()
    bound = tuning.default_radius(base, speed_ratio=a.speed_ratio)

    # 1. gradient tuning
    if a.reuse:
        saved = json.loads((a.out / "tuned_params.json").read_text())
        p = io.load_params(a.out / "tuned_params.json")
        result = tuning.TuneResult(params=p, history=saved["history"], seconds=saved["seconds"], spectral_radius=np.asarray(saved["spectral_radius"]), calibration=saved.get("calibration"))
    else:
        result = tuning.tune(base, iterations=a.iterations, batch_size=a.batch_size, n_steps=a.steps, seed=0, speed_ratio=a.speed_ratio, false_alarm_rate=a.false_alarm_rate)
        io.save_params(a.out / "tuned_params.json", result.params, history=result.history, spectral_radius=result.spectral_radius, seconds=result.seconds, calibration=result.calibration)
    budget = result.seconds
    print(f"gradient tuning: {len(result.history)} iterations in {budget:.1f} s")

    # 2. baselines at the same wall clock, on one fixed search batch (1/8 fault-free)
    search_batch = jaxfdi.sample_scenarios(a.search_batch, seed=777)
    rnd = tuning.search(tuning.random_candidates(seed=1), base, search_batch, n_steps=a.steps, budget=budget, radius=bound, desc="random search")
    t_eval = rnd["seconds"] / max(rnd["evaluated"], 1)
    n = 2
    while n < 48 and tuning.n_feasible(tuning.grid_candidates(n + 1), base, bound) * t_eval <= budget:
        n += 1
    grid = tuning.search(tuning.grid_candidates(n), base, search_batch, n_steps=a.steps, budget=budget, radius=bound, desc=f"grid search {n}^3")
    print(f"random search: {rnd['evaluated']} feasible candidates ({rnd['skipped']} skipped) in {rnd['seconds']:.1f} s, best score {rnd['score']:.1f} ms")
    print(f"grid search: {n}^3 grid, {grid['evaluated']} feasible candidates in {grid['seconds']:.1f} s, best score {grid['score']:.1f} ms")

    # 3. held-out evaluation with hard thresholds
    faulty, free = tuning.evaluation_batches(a.heldout, a.heldout, seed=HELDOUT_SEED)
    sets = {"default": base, "tuned (gradient)": result.params, "random search": rnd["params"], "grid search": grid["params"]}
    for name, p in (("default, calibrated h", base), ("grid search, calibrated h", grid["params"])):
        if p is not None:  # the tuned run's calibration on other gains (seed 1: other runs), outside the budgets
            cal = tuning.calibrate_thresholds(p, false_alarm_rate=a.false_alarm_rate, n_steps=a.steps, seed=1)
            sets[name] = tuning.with_gains(p, p.observer.k_r, p.observer.k_i, cal["threshold"])
    rows, per_fault, delays = evaluate(sets, faulty, free, a.steps)
    header = (f"held-out: {a.heldout} faulty runs (7 fault matrices) + {a.heldout} noisy fault-free runs, {a.steps} steps; "
              f"budget {budget:.0f} s each (gradient {len(result.history)} it x {a.batch_size}; random {rnd['evaluated']}; grid {n}^3 -> {grid['evaluated']} feasible)\n"
              f"observer radius bound for all four (min(0.999, plant PI loop ** speed_ratio), speed_ratio {a.speed_ratio:g}) {np.round(bound, 5).tolist()}\n")
    text = header + "\n" + table_text(rows)
    print("\n" + text)
    io.save_text(a.out / "table.txt", text)
    memory = json.loads((a.out / "memory.json").read_text()) if (a.out / "memory.json").exists() else None
    io.save_json(a.out / "results.json", dict(
        budget_s=budget, iterations=len(result.history), batch_size=a.batch_size, calibration=result.calibration, steps=a.steps, heldout=a.heldout, radius_bound=bound,
        random=dict(evaluated=rnd["evaluated"], seconds=rnd["seconds"], score=rnd["score"]),
        grid=dict(n_per_axis=n, evaluated=grid["evaluated"], seconds=grid["seconds"], score=grid["score"]),
        rows=rows, per_fault=per_fault, memory=memory,
    ))

    analyse(a.out, result.history, delays, labels_of(faulty))
    print(f"results in {a.out}/")


if __name__ == "__main__":
    main()
