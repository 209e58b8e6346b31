"""Gain tuning experiment: gradient tuning against random and grid search at EQUAL WORK
(simulated scenario-steps), compared at an equal false-alarm rate on held-out runs.

    python experiments/gain_tuning.py [--iterations 400] [--batch-size 512] [--heldout 4096]

A budget in wall-clock seconds favours whichever method the machine happens to run fastest
(and gives a faster machine a bigger grid), so the budget here is work: the number of
simulated scenario-steps (one scenario advanced by one sample; a gradient step counts its
minibatch once, although its backward pass costs several forward passes: the wall clock of
every method is reported next to it).

Both studies start from ``jaxfdi.default_params()`` with the observer gains reset to a
neutral point inside the loop bound (``K_R = 100``, ``K_I = 600`` on every joint; the
defaults themselves came from an earlier gradient run), hold count ``m = 5`` fixed (a static
integer the gradient cannot follow; a discrete outer loop over ``m`` would divide every
method's budget by the number of choices: left out for time, the same ``m`` for all):

A. "6 gains": ``tuning.tune(trainable=("k_r", "k_i"))`` (per-joint ``K_R``, ``K_I``; ``a``
   fixed at the default 0.15; thresholds from the false-alarm target). Its
   ``TuneResult.scenario_steps`` ``W`` (minibatches, re-calibrations and the final
   calibration) is the budget of the baselines: ``N = floor(W / (search_batch * steps))``
   simulated candidates each (candidates outside the observer-loop bound are skipped
   without simulating and cost nothing). Grid: ``n^3`` log grid of ``(k_r, k_i/k_r, h)``
   shared by the joints, ``n`` the largest whose feasible points fit ``N``. Random: log-uniform
   per joint ``(K_R, K_I/K_R, h)`` (9 numbers).
B. "9 gains + 3 thresholds": ``trainable=("k_r", "k_i", "effort_gain")`` (per-joint ``K_R``,
   ``K_I``, ``a``; thresholds from the false-alarm target). Random: the 12 numbers per joint
   (``a`` log-uniform in [0.02, 0.3]). A per-joint grid over 12 axes allows
   ``N^(1/12)`` points per axis (reported; under 2): the grid run is the best that fits, 4
   shared axes ``(k_r, k_i/k_r, h, a)``, ``n^4``.

Baselines are scored on one fixed search batch (3/4 faulty runs over the 7 fault matrices,
1/4 fault-free runs of ``tuning.fault_free_runs``, half of them at re-plan speed, like the
tuner's) by ``tuning.hard_score`` (mean isolation delay, a failed isolation costing the
horizon; any false alarm on the batch disqualifies).

Equal false-alarm rate: every method's best gains get their thresholds from the same
``tuning.calibrate_thresholds`` (same fault-free runs, seed ``CAL_SEED``, 65536 runs, target
2.5e-4 per run), outside every budget; these "calibrated h" rows are the comparison, the raw
rows (each method's own thresholds) are for the record. All rows run on held-out batches
(seed ``HELDOUT_SEED``, used nowhere else): ``heldout`` faulty runs, plain and with the
supervisor (``simulate(..., supervisor=True)``), and ``heldout`` fault-free runs. Paired
per-run differences ``tuned - baseline`` (calibrated rows, plain FDI) with a 95 % bootstrap
interval, per study.

Outputs in ``experiments/results/gain_tuning/``: ``results.json`` (everything: budgets,
scenario-steps and seconds per method, rows, calibrations, CPU), ``table.txt``,
``paired.json``, ``tuned_params.json`` (study B's tuned set, calibrated h;
``jaxfdi demo --params``), ``tuning.png``. ``memory.json`` (another benchmark) is left alone.
Each finished piece (a tuning run, a search, a calibration) is kept in ``OUT/steps``: a run stopped
(Ctrl-C, SIGTERM: exit 130 / 143 after the current piece) or killed continues with ``--resume``
and ends with the results of a run never stopped (``jaxfdi.steps``).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import jax

import jaxfdi
from jaxfdi.cli.stopping import run_steps
from jaxfdi.sim.devices import cpu_name

OUT = Path(__file__).resolve().parent / "results" / "gain_tuning"
HELDOUT_SEED = 424242
CAL_SEED = 1
CHECKPOINT_EVERY = 10  # iterations between checkpoints of a gradient run
SEARCH_SEED = 777
START = dict(k_r=100.0, k_i=600.0)
RANGES = dict(k_r=(5.0, 2000.0), ratio=(2.0, 40.0), threshold=(0.03, 1.0))
EFFORT_RANGE = (0.02, 0.3)
STUDIES = {
    "A": dict(title="6 gains (K_R, K_I per joint; a = 0.15 fixed)", trainable=("k_r", "k_i"), effort=False),
    "B": dict(title="9 gains + 3 thresholds (K_R, K_I, a per joint; h per joint)", trainable=("k_r", "k_i", "effort_gain"), effort=True),
}


def run_delays(metrics):
    """Per-run isolation delay in ms, NaN where not correctly isolated or undetectable."""
    import numpy as np

    ok = np.asarray(metrics.isolation_correct) & ~np.asarray(metrics.undetectable)
    return np.where(ok, np.asarray(metrics.isolation_delay) * 1e3, np.nan)


def concat(a, b):
    """Two ``Scenario`` batches one after the other."""
    import jax
    import numpy as np

    return jax.tree_util.tree_map(lambda x, y: np.concatenate([np.asarray(x), np.asarray(y)]), a, b)


def best_or_start(r: dict, base):
    """A search's best parameters, or the start ``base`` when no candidate passed (every one
    raised a false alarm on the search batch: its score is inf, and the row says so)."""
    return base if r["params"] is None else r["params"]


def search_batch(n: int, steps_dt: float):
    """The baselines' fixed search batch: 3/4 faulty (7 fault matrices), 1/4 fault-free
    (``fault_free_runs``: sampler moves and re-plan-speed moves)."""
    from jaxfdi import tuning
    from jaxfdi.core import faults

    n_free = n // 4
    faulty = jaxfdi.sample_scenarios(n - n_free, seed=SEARCH_SEED, faults=faults.all_fault_matrices(3)[1:])
    free = tuning.fault_free_runs(n_free, seed=SEARCH_SEED + 1)
    return concat(faulty, free)


class FeasibleRandom:
    """``tuning.random_candidates`` with the candidates outside the observer-loop bound
    rejected in vectorised chunks on the host (the same law as letting ``tuning.search`` skip
    them one by one, which costs more than a simulation per accepted candidate at a 0.2 %
    acceptance rate; rejected candidates are never simulated and cost no scenario-steps).
    ``rejected`` counts them."""

    def __init__(self, base, bound, chunk: int = 20000, **kw):
        from jaxfdi import tuning

        self.gen, self.base, self.bound, self.chunk, self.rejected = tuning.random_candidates(**kw), base, bound, chunk, 0

    def __iter__(self):
        import itertools

        import numpy as np

        from jaxfdi import tuning

        while True:
            block = list(itertools.islice(self.gen, self.chunk))
            ok = np.all(tuning.loop_radii(self.base, np.stack([c[0] for c in block]), np.stack([c[1] for c in block])) < self.bound, -1)
            for c, good in zip(block, ok):
                if good:
                    yield c
                else:
                    self.rejected += 1


def params_dict(p) -> dict:
    import numpy as np

    return dict(
        k_r=np.asarray(p.observer.k_r, np.float64).tolist(),
        k_i=np.asarray(p.observer.k_i, np.float64).tolist(),
        threshold=np.asarray(p.detector.threshold, np.float64).tolist(),
        effort_gain=np.asarray(p.detector.effort_gain, np.float64).tolist(),
    )


def from_dict(base, d: dict):
    from jaxfdi import tuning

    return tuning.with_gains(base, d["k_r"], d["k_i"], d["threshold"], d["effort_gain"])


def evaluate(sets: dict, faulty, free, steps: int):
    """Every parameter set of ``sets`` with hard thresholds on the held-out batches, the faulty
    one plain and supervised: ``(rows, delays)``."""
    import jax
    import numpy as np

    from jaxfdi import tuning

    rows, delays = {}, {}
    for name, p in sets.items():
        t0 = time.perf_counter()
        m_f = jax.device_get(jaxfdi.simulate(faulty, params=p, n_steps=steps))
        m_0 = jax.device_get(jaxfdi.simulate(free, params=p, n_steps=steps))
        m_s = jax.device_get(jaxfdi.simulate(faulty, params=p, n_steps=steps, supervisor=True))
        stats = tuning.hard_statistics(m_f, m_0)
        sup = tuning.hard_statistics(m_s, m_0)
        stats.update(
            supervised_isolation_delay_mean_ms=sup["isolation_delay_mean_ms"],
            supervised_isolation_delay_p95_ms=sup["isolation_delay_p95_ms"],
            supervised_false_alarm_rate_faulty=sup["false_alarm_rate_faulty"],
            supervised_missed=sup["missed"],
            spectral_radius=np.asarray(jaxfdi.spectral_radius(p.observer, p.dt)).tolist(),
            **params_dict(p),
        )
        rows[name] = stats
        delays[name] = run_delays(m_f)
        print(
            f"{name}: evaluated in {time.perf_counter() - t0:.1f} s: iso {stats['isolation_delay_mean_ms']:.2f} ms, FA free {stats['false_alarms_fault_free']}"
        )
    return rows, delays


COLS = [
    ("isolation_delay_mean_ms", "iso mean ms", "{:.2f}"),
    ("isolation_delay_p95_ms", "iso p95 ms", "{:.1f}"),
    ("false_alarms_fault_free", "FA fault-free", "{:d}"),
    ("false_alarm_rate_faulty", "FA faulty", "{:.2%}"),
    ("supervised_isolation_delay_mean_ms", "sup iso ms", "{:.2f}"),
    ("supervised_false_alarm_rate_faulty", "sup FA faulty", "{:.2%}"),
    ("missed", "missed", "{:d}"),
    ("isolation_accuracy", "isolated", "{:.2%}"),
]


def table_text(rows: dict) -> str:
    """The held-out table and the parameters of every row."""
    import numpy as np

    from jaxfdi import report

    table = report.format_table([dict(fault=name, **s) for name, s in rows.items()], columns=[("fault", "parameters", "{}")] + COLS)
    gains = "\n".join(
        f"{name}: K_R {np.round(s['k_r'], 1).tolist()}, K_I {np.round(s['k_i'], 1).tolist()}, a {np.round(s['effort_gain'], 3).tolist()}, "
        f"h {np.round(s['threshold'], 4).tolist()}, rho {np.round(s['spectral_radius'], 5).tolist()}"
        for name, s in rows.items()
    )
    return table + "\n\n" + gains + "\n"


def labels_of(scenarios):
    import numpy as np

    from jaxfdi.core import faults

    return np.array([faults.fault_label(f) for f in np.asarray(scenarios.fault)])


def paired(delays: dict, labels, reference: str) -> dict:
    """``reference - other`` per held-out run (ms), on the runs both isolate correctly: mean
    with a 95 % bootstrap interval (10,000 resamples of runs), the share of runs where the
    reference is faster / slower, and the mean per fault matrix (``labels`` (B,))."""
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
            runs=int(both.sum()),
            mean_difference_ms=float(diff.mean()),
            ci95_ms=np.percentile(boot, [2.5, 97.5]).tolist(),
            reference_faster=float(np.mean(diff < 0)),
            reference_slower=float(np.mean(diff > 0)),
            per_fault_ms={lab: float(np.mean((ref - d)[both & (labels == lab)])) for lab in dict.fromkeys(labels)},
        )
    return dict(reference=reference, against=out)


def paired_text(result: dict) -> str:
    ref = result["reference"]
    return "\n".join(
        f"{ref} - {name}: {r['mean_difference_ms']:+.3f} ms (95 % CI {r['ci95_ms'][0]:+.3f} .. {r['ci95_ms'][1]:+.3f}) over {r['runs']} runs isolated by both; "
        f"faster on {r['reference_faster']:.1%}, slower on {r['reference_slower']:.1%}"
        for name, r in result["against"].items()
    )


def plot(path: Path, studies: dict, delays: dict) -> None:
    """Per study: the tuner's surrogate and the baselines' best search score against
    scenario-steps; the tuned gains; the held-out delays of the calibrated rows."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(len(studies), 3, figsize=(16, 4.3 * len(studies)), squeeze=False)
    for row, (key, st) in enumerate(studies.items()):
        ax = axes[row]
        h = st["tuned"]["history"]
        ax[0].plot([r["scenario_steps"] for r in h], [r["delay_ms"] for r in h], color="C1", lw=0.8, label="gradient: surrogate expected delay (minibatch)")
        for c, name in (("C0", "random"), ("C2", "grid")):
            s = st[name]
            steps = np.arange(1, len(s["history"]) + 1) * s["batch"] * s["steps"]
            best = np.minimum.accumulate([r["score"] for r in s["history"]]) if s["history"] else []
            ax[0].plot(steps, best, color=c, drawstyle="steps-post", label=f"{name}: best hard score (search batch)")
        ax[0].axvline(st["budget_scenario_steps"], color="k", lw=0.6, ls=":")
        ax[0].set_ylim(0, 40)
        ax[0].set_xlabel("simulated scenario-steps")
        ax[0].set_ylabel("ms")
        ax[0].set_title(f"study {key}: {st['title']}", fontsize=9)
        ax[0].legend(fontsize=7)
        it = [r["iteration"] for r in h]
        for j in range(3):
            ax[1].plot(it, [r["k_r"][j] for r in h], color=f"C{j}", label=f"K_R joint {j + 1}")
            ax[1].plot(it, [r["k_i"][j] / 10 for r in h], color=f"C{j}", ls="--", label=f"K_I/10 joint {j + 1}")
        if st["effort"]:
            axb = ax[1].twinx()
            for j in range(3):
                axb.plot(it, [r["effort_gain"][j] for r in h], color=f"C{j}", ls=":", lw=0.9)
            axb.set_ylabel("a (dotted)")
        ax[1].set_xlabel("gradient iteration")
        ax[1].set_title("tuned gains")
        ax[1].legend(fontsize=7, ncol=2)
        shown = {k: d[np.isfinite(d)] for k, d in delays.items() if k.startswith(f"{key}:") and "calibrated" in k}
        every = np.concatenate(list(shown.values()))
        bins = np.geomspace(max(float(every.min()), 1.0), max(float(np.percentile(every, 99.9)), 20.0), 60)
        for name, d in shown.items():
            ax[2].hist(d, bins=bins, histtype="step", lw=1.3, label=f"{name.split(': ', 1)[1]}: mean {d.mean():.2f} ms")
        ax[2].set_xscale("log")
        ax[2].set_xlabel("isolation delay on held-out runs (ms, log)")
        ax[2].set_ylabel("runs")
        ax[2].set_title("same calibrated false-alarm rate, hard thresholds")
        ax[2].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=85)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=400)
    ap.add_argument("--false-alarm-rate", type=float, default=2.5e-4)
    ap.add_argument("--batch-size", type=int, default=512)
    ap.add_argument("--search-batch", type=int, default=1024)
    ap.add_argument("--heldout", type=int, default=4096)
    ap.add_argument("--calibration-runs", type=int, default=65536)
    ap.add_argument("--recalibrate-runs", type=int, default=24000, help="fault-free runs of the tuner's re-calibrations (its budget counts them)")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--studies", default="AB")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--resume", action="store_true", help="continue a stopped or killed run from the steps it finished (OUT/steps)")
    a = ap.parse_args(argv)
    jaxfdi.configure_cpu()
    jaxfdi.enable_compilation_cache()  # a resumed or repeated run reads its programs back
    identity = dict(
        options={k: v for k, v in vars(a).items() if k not in ("out", "resume")},
        start=START,
        ranges=RANGES,
        effort_range=EFFORT_RANGE,
        seeds=dict(heldout=HELDOUT_SEED, calibration=CAL_SEED, search=SEARCH_SEED),
        jax=jax.__version__,
        devices=len(jax.local_devices()),
    )
    return run_steps(lambda steps: run(a, steps), a.out / "steps", identity, a.resume, sys.argv[1:] if argv is None else argv, "experiments/gain_tuning.py")


def run(a, steps) -> None:
    """The whole study, each long piece a step of ``steps`` (``jaxfdi.steps.StepStore``); the
    gradient runs keep their iterations in ``OUT/checkpoints`` too, so a stop inside one loses
    at most ``CHECKPOINT_EVERY`` iterations."""
    import numpy as np

    from jaxfdi import io, tuning

    default = jaxfdi.default_params()
    base = tuning.with_gains(default, START["k_r"], START["k_i"], default.detector.threshold)
    bound = tuning.default_radius(base)
    start_rho = tuning.loop_radii(base, base.observer.k_r, base.observer.k_i)
    assert np.all(start_rho < bound), (start_rho, bound)
    batch = search_batch(a.search_batch, float(base.dt))

    studies = {}
    for key in a.studies:
        spec = STUDIES[key]

        def run_tune(spec=spec, key=key):
            r = tuning.tune(
                base,
                iterations=a.iterations,
                batch_size=a.batch_size,
                n_steps=a.steps,
                seed=0,
                false_alarm_rate=a.false_alarm_rate,
                trainable=spec["trainable"],
                calibration_runs=a.calibration_runs,
                recalibrate_runs=a.recalibrate_runs,
                checkpoint=a.out / "checkpoints" / f"tune_{key}.npz",
                checkpoint_every=CHECKPOINT_EVERY,
                resume=a.resume,
                stop=steps.stop,
            )
            return dict(
                params=params_dict(r.params),
                history=r.history,
                seconds=r.seconds,
                scenario_steps=int(r.scenario_steps),
                spectral_radius=np.asarray(r.spectral_radius).tolist(),
                calibration=r.calibration,
            )

        tuned = steps(f"tune_{key}", run_tune)
        (a.out / "checkpoints" / f"tune_{key}.npz").unlink(missing_ok=True)  # the step holds the result now
        budget = int(tuned["scenario_steps"])
        n_cand = budget // (a.search_batch * a.steps)
        print(f"study {key}: gradient {len(tuned['history'])} it, {budget:.4g} scenario-steps in {tuned['seconds']:.0f} s -> {n_cand} candidates per baseline")
        extra = dict(effort_gain=EFFORT_RANGE) if spec["effort"] else {}

        def run_random(extra=extra, n_cand=n_cand, key=key):
            t0 = time.perf_counter()
            cands = FeasibleRandom(base, bound, seed=1 if key == "A" else 2, **RANGES, **extra)
            r = tuning.search(cands, base, batch, n_steps=a.steps, radius=bound, max_evaluated=n_cand)
            return dict(
                params=params_dict(best_or_start(r, base)),
                score=r["score"],
                evaluated=r["evaluated"],
                skipped=r["skipped"] + cands.rejected,
                seconds=time.perf_counter() - t0,
                history=r["history"],
            )

        rnd = steps(f"random_{key}", run_random)
        n = 2
        while tuning.n_feasible(tuning.grid_candidates(n + 1, **RANGES, **extra), base, bound) <= n_cand:
            n += 1
        cands = tuning.grid_candidates(n, **RANGES, **extra)
        n_grid_feasible = tuning.n_feasible(cands, base, bound)

        def run_grid(cands=cands, key=key, n=n, n_cand=n_cand):
            r = tuning.search(cands, base, batch, n_steps=a.steps, radius=bound, max_evaluated=n_cand)
            return dict(
                params=params_dict(best_or_start(r, base)),
                score=r["score"],
                evaluated=r["evaluated"],
                skipped=r["skipped"],
                seconds=r["seconds"],
                history=r["history"],
            )

        grid = steps(f"grid_{key}", run_grid)
        dims = 4 if spec["effort"] else 3
        cost = a.search_batch * a.steps
        for d in (rnd, grid):
            d.update(batch=a.search_batch, steps=a.steps, scenario_steps=d["evaluated"] * cost)
        grid.update(n_per_axis=n, axes=dims, points=len(cands), feasible_points=n_grid_feasible)
        studies[key] = dict(
            title=spec["title"],
            trainable=list(spec["trainable"]),
            effort=spec["effort"],
            budget_scenario_steps=budget,
            candidates_per_baseline=n_cand,
            per_joint_grid_points_per_axis=float(n_cand ** (1.0 / (12 if spec["effort"] else 9))),
            tuned=tuned,
            random=rnd,
            grid=grid,
        )
        print(
            f"study {key}: random {rnd['evaluated']} evaluated ({rnd['skipped']} skipped) in {rnd['seconds']:.0f} s, best {rnd['score']:.2f} ms; "
            f"grid {n}^{dims} ({n_grid_feasible} feasible) {grid['evaluated']} evaluated in {grid['seconds']:.0f} s, best {grid['score']:.2f} ms"
        )

    # equal false-alarm rate: the same calibration for every method's best gains
    sets, calib = {}, {}
    start_cal = steps(
        "cal_start",
        lambda: tuning.calibrate_thresholds(base, false_alarm_rate=a.false_alarm_rate, n_runs=a.calibration_runs, n_steps=a.steps, seed=CAL_SEED),
    )
    calib["start"] = start_cal
    sets["start (K_R 100, K_I 600), calibrated h"] = tuning.with_gains(base, base.observer.k_r, base.observer.k_i, start_cal["threshold"])
    for key, st in studies.items():
        for method, label in (("tuned", "tuned (gradient)"), ("random", "random search"), ("grid", "grid search")):
            p = from_dict(base, st[method]["params"])
            sets[f"{key}: {label}, own h"] = p
            cal = steps(
                f"cal_{key}_{method}",
                lambda p=p: tuning.calibrate_thresholds(p, false_alarm_rate=a.false_alarm_rate, n_runs=a.calibration_runs, n_steps=a.steps, seed=CAL_SEED),
            )
            calib[f"{key}: {method}"] = cal
            sets[f"{key}: {label}, calibrated h"] = tuning.with_gains(p, p.observer.k_r, p.observer.k_i, cal["threshold"], p.detector.effort_gain)

    faulty, free = tuning.evaluation_batches(a.heldout, a.heldout, seed=HELDOUT_SEED)
    rows, delays = evaluate(sets, faulty, free, a.steps)
    labels = labels_of(faulty)
    pairs = {
        key: paired({k: d for k, d in delays.items() if k.startswith(f"{key}:") and "calibrated" in k}, labels, f"{key}: tuned (gradient), calibrated h")
        for key in studies
    }
    if "A" in studies and "B" in studies:
        pairs["B vs A"] = paired(
            {k: delays[k] for k in ("B: tuned (gradient), calibrated h", "A: tuned (gradient), calibrated h")}, labels, "B: tuned (gradient), calibrated h"
        )

    # text
    lines = [
        f"CPU: {cpu_name()} ({os.cpu_count()} cores); held-out seed {HELDOUT_SEED}: {a.heldout} faulty runs (7 fault matrices; plain and supervised) + "
        f"{a.heldout} noisy fault-free runs, {a.steps} steps; hold m = 5 for all",
        f"calibrated h: calibrate_thresholds on {a.calibration_runs} fault-free runs, seed {CAL_SEED}, target {a.false_alarm_rate:g} per run, the same for every row",
        f"observer loop bound for all methods {np.round(bound, 5).tolist()}; gradient start K_R {START['k_r']:g}, K_I {START['k_i']:g} (rho {np.round(start_rho, 5).tolist()})",
        "",
    ]
    for key, st in studies.items():
        t, r, g = st["tuned"], st["random"], st["grid"]
        lines += [
            f"study {key}: {st['title']}",
            f"  budget W = {st['budget_scenario_steps']:.4g} scenario-steps -> {st['candidates_per_baseline']} candidates x {a.search_batch} runs x {a.steps} steps per baseline"
            + (
                f"; a per-joint grid over 12 axes would get {st['per_joint_grid_points_per_axis']:.2f} points per axis"
                if st["effort"]
                else f"; a per-joint grid over 9 axes would get {st['per_joint_grid_points_per_axis']:.2f} points per axis"
            ),
            f"  gradient: {len(t['history'])} it x {a.batch_size} + re-calibrations + final calibration: {t['scenario_steps']:.4g} scenario-steps, {t['seconds']:.0f} s",
            f"  random:   {r['evaluated']} candidates ({r['skipped']} outside the loop bound skipped): {r['scenario_steps']:.4g} scenario-steps, {r['seconds']:.0f} s, best search score {r['score']:.2f} ms",
            f"  grid:     {g['n_per_axis']}^{g['axes']} = {g['points']} points, {g['feasible_points']} inside the bound, {g['evaluated']} evaluated: {g['scenario_steps']:.4g} scenario-steps, "
            f"{g['seconds']:.0f} s, best search score {g['score']:.2f} ms",
            "",
        ]
    text = (
        "\n".join(lines)
        + "\n"
        + table_text(rows)
        + "\npaired differences (calibrated h, plain FDI, held-out runs):\n"
        + "\n".join(paired_text(p) for p in pairs.values())
        + "\n"
    )
    print("\n" + text)
    io.save_text(a.out / "table.txt", text)
    slim = {
        key: dict(
            {k: v for k, v in st.items() if k not in ("tuned", "random", "grid")},
            tuned={k: v for k, v in st["tuned"].items() if k != "history"} | dict(iterations=len(st["tuned"]["history"])),
            random={k: v for k, v in st["random"].items() if k != "history"},
            grid={k: v for k, v in st["grid"].items() if k != "history"},
        )
        for key, st in studies.items()
    }
    io.save_json(
        a.out / "results.json",
        dict(
            cpu=cpu_name(),
            cpu_count=os.cpu_count(),
            budget="scenario-steps",
            iterations=a.iterations,
            batch_size=a.batch_size,
            search_batch=a.search_batch,
            steps=a.steps,
            heldout=a.heldout,
            heldout_seed=HELDOUT_SEED,
            calibration_seed=CAL_SEED,
            calibration_runs=a.calibration_runs,
            false_alarm_rate=a.false_alarm_rate,
            hold=5,
            start=START,
            ranges=RANGES,
            effort_range=EFFORT_RANGE,
            radius_bound=bound,
            studies=slim,
            calibrations=calib,
            rows=rows,
        ),
    )
    io.save_json(a.out / "paired.json", pairs)
    if "B" in studies:
        tb = studies["B"]["tuned"]
        io.save_params(
            a.out / "tuned_params.json",
            sets["B: tuned (gradient), calibrated h"],
            study="B",
            history=tb["history"],
            seconds=tb["seconds"],
            scenario_steps=tb["scenario_steps"],
            calibration=calib["B: tuned"],
            calibration_seed=CAL_SEED,
        )
    plot(a.out / "tuning.png", studies, delays)
    print(f"results in {a.out}/")
    return None


if __name__ == "__main__":
    raise SystemExit(main())
