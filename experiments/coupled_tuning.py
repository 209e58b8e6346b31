"""FDI on the coupled arm, tuned by gradients, against the derivative-free optimizers a user
would pick instead, at an equal budget of simulated work.

    python experiments/coupled_tuning.py [--out DIR] [--quick]

The residual is ``jaxfdi.residuals.TorqueSettings`` (the momentum observer on the coupled arm's
nominal rigid model, smoothed, with a state-dependent threshold from the model uncertainty along
the motion): 24 tunable numbers, per joint ``K_O``, the smoothing pole, the tracking filter's
``alpha``, four uncertainty margins (inertial, velocity, gravity, Coulomb) and the command gain
``a``. Two studies: "6" tunes ``K_O`` and the smoothing (6 numbers), "24" all of them.

Batches (every one: the coupled arm in a vertical plane, 5 % mismatch of masses, centres of mass,
inertias, friction and motors, encoder noise 2e-4 rad, every joint moving >= 0.3 rad, onsets at
10-80 % of the move; faulty runs cycle through the 7 non-zero fault matrices; fault-free runs
half at re-plan speeds, ``tuning.fault_free_runs``), each from its own seed:

- tuning: ``TUNE_FAULTY`` faulty + ``TUNE_FREE`` fault-free runs of 0.8-1.4 s moves, 1800
  samples: the one objective every method minimises, ``tuning.objective`` with the ``"max"``
  rule (the expected isolation delay at each joint's largest healthy peak of the fault-free
  runs: the calibration's own rule on a smaller pool), at a fixed sigmoid temperature. The first
  study (36 fault-free runs, Gumbel thresholds for ``FA_TARGET`` false alarms per run) let every
  tuner shrink margins in directions those runs did not see and lose to the defaults on held-out
  runs; the max over 256 runs sees the tail events at rates down to about 1/256;
- calibration: ``CAL_RUNS`` fault-free runs of 1-2 s moves, 3000 samples: every method's result
  gets the same thresholds rule, the largest healthy window peak of these runs per joint;
- held-out: ``HELD_FAULTY`` faulty and ``HELD_FREE`` fault-free runs like the calibration's,
  used for nothing else: the table, plain FDI and with the supervisor.

Equal budget. A budget is a number of objective evaluations on the tuning batch (each simulates
its ``(TUNE_FAULTY + TUNE_FREE) x TUNE_STEPS`` scenario-steps). A gradient evaluation costs more than a
forward one: it is charged the measured wall-clock ratio of ``value_and_grad`` to ``value`` on
this machine, so Adam gets ``budget / ratio`` steps. Methods: Adam (optax) from the defaults;
random search, uniform in a box of +-``BOX`` around the defaults in the tuner's unconstrained
coordinates (``tuning.to_log``); a grid over one shared offset per parameter group (every joint
moved together; ``n`` points per axis, the largest ``n^groups`` within the budget: with the
8 groups of study "24" both budgets allow one point per axis, so its grid is the defaults); CMA-ES
(``cmaes``) from the defaults with step ``0.5`` inside the box; Optuna's TPE sampler in the box.
Each method's best evaluated point on the tuning objective is its result. Two budgets, 10
evaluations and ten times that.

Outputs in ``experiments/results/coupled_tuning/``: ``defaults.json`` (the calibrated defaults'
row: the start every method shares; ``--defaults-only`` writes it alone), ``gap.json`` (each joint's
largest healthy peak of the objective's fault-free pool against the calibration's, for the
defaults and the shipped result; ``--gap-only``), ``results.json`` (every row, the budgets,
the cost ratio, seconds, the CPU), ``table.md``, ``tuned_params.json`` (the gradient result of
study "24" at the large budget, calibrated: ``jaxfdi.io.load_params``). ``--quick`` runs every
step at a tiny size (the test suite's check that the path works; its numbers mean nothing).
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.flatten_util import ravel_pytree

import jaxfdi
from jaxfdi import tuning
from jaxfdi.seeds import stream_seed
from jaxfdi.sim.devices import scan_options, scenario_mesh, shard_scenarios
from jaxfdi.sim.run import cast_floats
from jaxfdi.tuning.baselines import hard_statistics

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "experiments" / "results" / "coupled_tuning"
BATCH = dict(plant="rigid", mismatch=0.05, com_mismatch=0.05, encoder_noise=2e-4, min_move=0.3, onset_range=(0.1, 0.8))
SEEDS = dict(tune=101, calibration=202, heldout=303, random=404, cmaes=505, tpe=606)
FA_TARGET = 5e-4  # false alarms per fault-free run in the objective's Gumbel thresholds
BOX = 1.5  # half-width of the search box in unconstrained coordinates (log: a factor e^1.5 = 4.5)
TEMPERATURE = 0.02  # V of x_c1, scaled by tuning.residual_scale
STUDIES = {"6": ("k_o", "smoothing"), "24": ("k_o", "smoothing", "alpha", "acc_margin", "vel_margin", "gravity_margin", "coulomb_margin", "effort_gain")}
SIZES = dict(
    full=dict(
        TUNE_FAULTY=84,
        TUNE_FREE=256,
        TUNE_STEPS=1800,
        TUNE_MOVES=(0.8, 1.4),
        CAL_RUNS=8192,
        HELD_FAULTY=2100,
        HELD_FREE=2048,
        STEPS=3000,
        MOVES=(1.0, 2.0),
        BUDGETS=(10, 100),
        STUDIES=("24", "6"),
    ),
    quick=dict(  # one shape for every batch and horizon: each program compiles once
        TUNE_FAULTY=8,
        TUNE_FREE=8,
        TUNE_STEPS=400,
        TUNE_MOVES=(0.2, 0.3),
        CAL_RUNS=8,
        HELD_FAULTY=8,
        HELD_FREE=8,
        STEPS=400,
        MOVES=(0.2, 0.3),
        BUDGETS=(2,),
        STUDIES=("24",),
    ),
)


def batch(n_faulty: int, n_free: int, seed: int, duration) -> tuple:
    """``(faulty, fault_free)`` scenario batches of the study's distribution from ``seed``."""
    faults = jaxfdi.all_fault_matrices(3)[1:]
    kw = dict(BATCH, duration_range=duration)
    faulty = jaxfdi.sample_scenarios(n_faulty, seed=stream_seed(seed, "evaluation_faulty"), faults=faults, **kw) if n_faulty else None
    free = tuning.fault_free_runs(n_free, seed=stream_seed(seed, "evaluation_fault_free"), **kw)
    return faulty, free


def lanes_ready(sc):
    """A scenario batch as the objective takes it: float32, uint32 seeds."""
    return jaxfdi.sim.prepare_batch(jaxfdi.Arm(), jaxfdi.default_params(generator="torque"), sc, 10, jnp.float32)[1]


@dataclasses.dataclass
class Problem:
    """The tuning objective of one study in the tuner's unconstrained coordinates ``x`` (flat)."""

    base: jaxfdi.SimParams
    trainable: tuple
    x0: np.ndarray
    unravel: object
    value: object  # x -> objective (ms)
    value_and_grad: object
    cost_ratio: float = 1.0  # measured seconds of value_and_grad / value

    def evaluate(self, x) -> float:
        v = float(self.value(jnp.asarray(x, jnp.float32)))
        return v if np.isfinite(v) else float("inf")


def spread(sc):
    """A prepared batch split over the local devices (``jaxfdi.configure_cpu``: one per core) when
    its size allows, so the objective's programs use every core as ``simulate`` does."""
    devices = jax.local_devices()
    if len(devices) == 1 or sc.theta_start.shape[0] % len(devices):
        return sc
    return shard_scenarios(sc, scenario_mesh(devices))


def options(features) -> dict:
    """The simulator's XLA options for a program of ``features``' layout."""
    return scan_options(jax.local_devices(), features.layout)


def rows_of(sc, idx):
    """Rows ``idx`` of a prepared scenario batch."""
    n = sc.theta_start.shape[0]
    return jax.tree_util.tree_map(lambda a: a[idx] if np.ndim(a) and np.shape(a)[0] == n else a, sc)


def make_problem(base, trainable, faulty, free, n_steps: int) -> Problem:
    """The objective: ``tuning.objective`` with the ``"max"`` threshold rule on the fault-free
    pool. A value is one forward pass over the faulty runs and the pool (the simulator's layout);
    a gradient first finds the pool's tail runs forward (``tuning.tail_runs``, each joint's 2
    largest peaks) and then differentiates through the faulty runs and those alone: the same
    value, and the exact gradient of the max, at the cost of ``TUNE_FAULTY + 2 J`` runs."""
    lp0 = {k: v for k, v in tuning.to_log(base).items() if k in trainable}
    x0, unravel = ravel_pytree({k: np.asarray(v, np.float64) for k, v in lp0.items()})
    base32 = cast_floats(base, jnp.float32)
    settings = cast_floats(tuning.make_settings(base, temperature=TEMPERATURE * tuning.residual_scale(base), false_alarm_rate=FA_TARGET), jnp.float32)
    hold = int(base.detector.hold)
    faulty, free = spread(lanes_ready(faulty)), spread(lanes_ready(free))

    def log_params(x):
        return jax.tree_util.tree_map(lambda v: jnp.asarray(v, jnp.float32), unravel(x))

    def f(x, free_, features):
        return tuning.objective(log_params(x), base32, faulty, free_, settings, n_steps, hold, 64, "max", features)[0]

    value = jax.jit(lambda x: f(x, free, tuning.FORWARD), compiler_options=options(tuning.FORWARD))
    vg = jax.jit(jax.value_and_grad(lambda x, tail: f(x, tail, tuning.GRADIENT)), compiler_options=options(tuning.GRADIENT))

    def value_and_grad(x):
        peaks = tuning.window_peaks(tuning.from_log(base32, log_params(x)), free, n_steps)
        return vg(x, spread(rows_of(free, tuning.tail_runs(peaks, 2))))

    return Problem(base, trainable, np.asarray(x0), unravel, value, value_and_grad)


def measure_cost(problem: Problem, repeats: int = 3) -> float:
    """Wall-clock ratio of a gradient evaluation to a forward one (both compiled first)."""
    x = jnp.asarray(problem.x0, jnp.float32)
    jax.block_until_ready(problem.value(x))
    jax.block_until_ready(problem.value_and_grad(x))
    times = {}
    for name, fn in (("value", problem.value), ("grad", problem.value_and_grad)):
        t0 = time.perf_counter()
        for _ in range(repeats):
            jax.block_until_ready(fn(x))
        times[name] = (time.perf_counter() - t0) / repeats
    return times["grad"] / times["value"]


def run_gradient(problem: Problem, budget: int) -> dict:
    """Adam from the defaults, ``budget / cost_ratio`` steps (cosine-decayed step 0.1)."""
    steps = max(1, int(budget / problem.cost_ratio))
    opt = optax.adam(optax.cosine_decay_schedule(0.1, steps, alpha=0.1))
    x = jnp.asarray(problem.x0, jnp.float32)
    state = opt.init(x)
    best, history = (float("inf"), problem.x0), []
    for _ in range(steps):
        v, g = problem.value_and_grad(x)
        v = float(v)
        history.append(v)
        if np.isfinite(v) and v < best[0]:
            best = (v, np.asarray(x))
        if not np.all(np.isfinite(np.asarray(g))):
            break
        updates, state = opt.update(g, state)
        x = optax.apply_updates(x, updates)
    return dict(x=best[1], value=best[0], evaluations=len(history), history=history)


def run_points(problem: Problem, points) -> dict:
    """Evaluates ``points`` in order; the best one."""
    best, history = (float("inf"), problem.x0), []
    for x in points:
        v = problem.evaluate(x)
        history.append(v)
        if v < best[0]:
            best = (v, np.asarray(x))
    return dict(x=best[1], value=best[0], evaluations=len(history), history=history)


def random_points(problem: Problem, budget: int, seed: int):
    rng = np.random.default_rng(seed)
    return [problem.x0 + rng.uniform(-BOX, BOX, problem.x0.shape) for _ in range(budget)]


def grid_points(problem: Problem, budget: int) -> list:
    """One shared offset per parameter group (every joint of the group moved together)."""
    groups = len(problem.trainable)
    n = max(1, int(np.floor(budget ** (1.0 / groups) + 1e-9)))
    axis = np.linspace(-BOX, BOX, n) if n > 1 else np.zeros(1)
    sizes = [np.size(problem.unravel(problem.x0)[k]) for k in problem.trainable]
    mesh = np.stack(np.meshgrid(*([axis] * groups), indexing="ij"), -1).reshape(-1, groups)
    return [problem.x0 + np.repeat(offset, sizes) for offset in mesh]


def run_cmaes(problem: Problem, budget: int, seed: int) -> dict:
    from cmaes import CMA

    bounds = np.stack([problem.x0 - BOX, problem.x0 + BOX], -1)
    es = CMA(mean=problem.x0.astype(np.float64), sigma=0.5, bounds=bounds, seed=seed)
    best, history = (float("inf"), problem.x0), []
    while len(history) < budget:
        told = []
        for _ in range(es.population_size):
            x = es.ask()
            v = problem.evaluate(x) if len(history) < budget else float("inf")
            history.append(v)
            if v < best[0]:
                best = (v, np.asarray(x))
            told.append((x, v if np.isfinite(v) else 1e9))
        es.tell(told)
    return dict(x=best[1], value=best[0], evaluations=min(len(history), budget), history=history[:budget])


def run_tpe(problem: Problem, budget: int, seed: int) -> dict:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(sampler=optuna.samplers.TPESampler(seed=seed))
    lo, hi = problem.x0 - BOX, problem.x0 + BOX
    history = []

    def objective(trial):
        x = np.array([trial.suggest_float(f"x{i}", lo[i], hi[i]) for i in range(problem.x0.size)])
        v = problem.evaluate(x)
        history.append(v)
        return v if np.isfinite(v) else 1e9

    study.enqueue_trial({f"x{i}": float(v) for i, v in enumerate(problem.x0)})  # the defaults first, as the others start there
    study.optimize(objective, n_trials=budget)
    x = np.array([study.best_params[f"x{i}"] for i in range(problem.x0.size)])
    return dict(x=x, value=float(study.best_value), evaluations=len(history), history=history)


def tuned_params(problem: Problem, x, threshold) -> jaxfdi.SimParams:
    """Concrete float64 ``SimParams`` of point ``x`` with thresholds ``threshold`` (J,)."""
    values = tuning.natural(problem.base, {k: np.asarray(v, np.float64) for k, v in problem.unravel(np.asarray(x, np.float64)).items()})
    return tuning.with_tuned(problem.base, {k: np.asarray(v, np.float64) for k, v in values.items()}, threshold)


def calibrated(params, cal_free, n_steps: int) -> jaxfdi.SimParams:
    """``params`` with every joint's threshold at the largest healthy window peak of the calibration runs."""
    peaks = np.asarray(tuning.window_peaks(cast_floats(params, jnp.float32), lanes_ready(cal_free), n_steps), np.float64)
    return tuning.with_threshold(params, np.maximum(np.max(peaks, 0), 1e-6))


def held_out(params, faulty, free, n_steps: int) -> dict:
    """The table row of ``params`` on the held-out batches, plain FDI and with the supervisor."""
    m_faulty = jax.device_get(jaxfdi.simulate(faulty, params=params, n_steps=n_steps))
    m_free = jax.device_get(jaxfdi.simulate(free, params=params, n_steps=n_steps))
    stats = hard_statistics(m_faulty, m_free)
    iso = np.asarray(m_faulty.isolation_correct)
    delay = np.where(iso, np.asarray(m_faulty.isolation_delay), n_steps * float(params.dt)) * 1e3  # a miss costs the horizon
    sup = jax.device_get(jaxfdi.simulate(faulty, params=params, n_steps=n_steps, supervisor=True))
    reach = np.asarray(sup.isolation_correct) & ~np.asarray(sup.truly_unreachable)
    excess = np.asarray(sup.excess_error)[reach]
    stats |= dict(
        isolated_all=float(iso.mean()),
        supervised_false_alarm_rate=float(np.mean(np.asarray(sup.false_alarm))),
        supervised_excess_le_1mm=float(np.mean(excess <= 1e-3)) if excess.size else float("nan"),
        supervised_reachable_isolated=int(reach.sum()),
    )
    return dict(stats=stats, delays=delay)


def paired(delays: np.ndarray, ref: np.ndarray) -> dict:
    """Mean of ``delays - ref`` (ms, per held-out faulty run) and its 95 % normal interval."""
    d = delays - ref
    half = 1.96 * float(np.std(d, ddof=1)) / np.sqrt(d.size) if d.size > 1 else float("nan")
    return dict(mean_ms=float(np.mean(d)), ci95_ms=[float(np.mean(d)) - half, float(np.mean(d)) + half])


METHODS = ("gradient", "random", "grid", "cmaes", "tpe")

# the statistics of a row beside hard_statistics' (docs/metrics.md, "The coupled-arm tuning study")
ROW_COLUMNS = (
    "objective_ms",
    "evaluations",
    "budget_spent",
    "scenario_steps",
    "isolated_all",
    "supervised_false_alarm_rate",
    "supervised_excess_le_1mm",
    "supervised_reachable_isolated",
    "paired_vs_gradient",
)


def run_method(name: str, problem: Problem, budget: int) -> dict:
    if name == "gradient":
        return run_gradient(problem, budget)
    if name == "random":
        return run_points(problem, random_points(problem, budget, SEEDS["random"]))
    if name == "grid":
        return run_points(problem, grid_points(problem, budget))
    if name == "cmaes":
        return run_cmaes(problem, budget, SEEDS["cmaes"])
    return run_tpe(problem, budget, SEEDS["tpe"])


def study(label: str, size: dict, data: dict, base) -> list:
    """Every method at both budgets on study ``label``: rows with the held-out statistics."""
    problem = make_problem(base, STUDIES[label], *data["tune"], size["TUNE_STEPS"])
    problem.cost_ratio = measure_cost(problem)
    print(f"study {label}: {problem.x0.size} numbers, a gradient evaluation costs {problem.cost_ratio:.2f} forward ones", flush=True)
    rows = []
    for budget in size["BUDGETS"]:
        for name in METHODS:
            t0 = time.perf_counter()
            res = run_method(name, problem, budget)
            seconds = time.perf_counter() - t0
            params = calibrated(tuned_params(problem, res["x"], base.detector.threshold), data["calibration"], size["STEPS"])
            ev = held_out(params, *data["heldout"], size["STEPS"])
            spent = res["evaluations"] * (problem.cost_ratio if name == "gradient" else 1.0)
            rows.append(
                dict(
                    study=label,
                    budget=budget,
                    method=name,
                    objective_ms=res["value"],
                    evaluations=res["evaluations"],
                    budget_spent=spent,
                    scenario_steps=spent * (size["TUNE_FAULTY"] + size["TUNE_FREE"]) * size["TUNE_STEPS"],
                    seconds=seconds,
                    params=jaxfdi.io.params_to_dict(params),
                    sim_params=params,
                    stats=ev["stats"],
                    delays=ev["delays"],
                )
            )
            s = ev["stats"]
            print(
                f"  budget {budget:4d} {name:8s}: objective {res['value']:8.2f} ms, held-out isolated {s['isolated_all']:.4f}, "
                f"delay {s['isolation_delay_mean_ms']:.1f} / {s['isolation_delay_p95_ms']:.1f} ms, FA {s['false_alarms_fault_free']}/{s['n_fault_free']} ({seconds:.0f} s)",
                flush=True,
            )
    for budget in size["BUDGETS"]:
        ref = next(r for r in rows if r["budget"] == budget and r["method"] == "gradient")
        for r in rows:
            if r["budget"] == budget:
                r["paired_vs_gradient"] = paired(r["delays"], ref["delays"])
    return rows


def table(rows: list, start: dict | None = None) -> str:
    head = "| study | budget | method | objective (ms) | held-out isolated | delay mean / p95 (ms) | false alarms (fault-free) | minus gradient, 95 % CI (ms) | seconds |"
    lines = [head, "|" + "---|" * 9]
    if start is not None:
        s = start["stats"]
        lines.append(
            f"| - | 0 | defaults | - | {100 * s['isolated_all']:.2f} % | {s['isolation_delay_mean_ms']:.1f} / {s['isolation_delay_p95_ms']:.1f} | "
            f"{s['false_alarms_fault_free']} / {s['n_fault_free']} | - | - |"
        )
    for r in rows:
        s, p = r["stats"], r["paired_vs_gradient"]
        ci = "-" if r["method"] == "gradient" else f"{p['mean_ms']:+.2f} [{p['ci95_ms'][0]:+.2f}, {p['ci95_ms'][1]:+.2f}]"
        lines.append(
            f"| {r['study']} | {r['budget']} | {r['method']} | {r['objective_ms']:.2f} | {100 * s['isolated_all']:.2f} % | "
            f"{s['isolation_delay_mean_ms']:.1f} / {s['isolation_delay_p95_ms']:.1f} | {s['false_alarms_fault_free']} / {s['n_fault_free']} | {ci} | {r['seconds']:.0f} |"
        )
    return "\n".join(lines) + "\n"


def defaults_row(size: dict, data: dict, base) -> dict:
    """The untuned start of every method (the defaults of ``generator="torque"``), calibrated by
    the same rule and judged on the same held-out batch: the baseline a tuner must beat."""
    params = calibrated(base, data["calibration"], size["STEPS"])
    return dict(method="defaults", params=jaxfdi.io.params_to_dict(params), stats=held_out(params, *data["heldout"], size["STEPS"])["stats"])


def threshold_gap(size: dict, data: dict, params_by_name: dict) -> dict:
    """Why the objective and the held-out batch disagree: per parameter set, each joint's largest
    healthy peak in the objective's fault-free pool (its thresholds) against the calibration's
    (the thresholds the held-out runs get), and the calibration runs above the pool's maximum."""
    out = {}
    for name, params in params_by_name.items():
        p32 = cast_floats(params, jnp.float32)
        pool = np.asarray(tuning.window_peaks(p32, lanes_ready(data["tune"][1]), size["TUNE_STEPS"]), np.float64)
        cal = np.asarray(tuning.window_peaks(p32, lanes_ready(data["calibration"]), size["STEPS"]), np.float64)
        out[name] = dict(
            pool_max=pool.max(0).tolist(),
            calibration_max=cal.max(0).tolist(),
            ratio=(cal.max(0) / pool.max(0)).tolist(),
            calibration_runs_above_pool_max=(cal > pool.max(0)).sum(0).tolist(),
        )
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(OUT), help="results folder")
    ap.add_argument("--quick", action="store_true", help="every step at a tiny size (a check that the path runs)")
    ap.add_argument("--defaults-only", action="store_true", help="only the calibrated defaults' row (defaults.json)")
    ap.add_argument("--gap-only", action="store_true", help="only the threshold gap of the defaults and tuned_params.json (gap.json)")
    args = ap.parse_args(argv)
    jaxfdi.configure_cpu()  # one JAX device per core (before JAX starts): every program uses them all
    size = SIZES["quick" if args.quick else "full"]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    base = jaxfdi.default_params(generator="torque")
    data = dict(
        tune=batch(size["TUNE_FAULTY"], size["TUNE_FREE"], SEEDS["tune"], size["TUNE_MOVES"]),
        calibration=batch(0, size["CAL_RUNS"], SEEDS["calibration"], size["MOVES"])[1],
        heldout=batch(size["HELD_FAULTY"], size["HELD_FREE"], SEEDS["heldout"], size["MOVES"]),
    )
    if args.gap_only:
        tuned = jaxfdi.io.load_params(out / "tuned_params.json")
        jaxfdi.io.save_json(out / "gap.json", threshold_gap(size, data, dict(defaults=base, tuned=tuned)))
        return 0
    start = defaults_row(size, data, base)
    jaxfdi.io.save_json(out / "defaults.json", start)
    s = start["stats"]
    print(
        f"defaults: held-out isolated {s['isolated_all']:.4f}, delay {s['isolation_delay_mean_ms']:.1f} / {s['isolation_delay_p95_ms']:.1f} ms, FA {s['false_alarms_fault_free']}/{s['n_fault_free']}",
        flush=True,
    )
    if args.defaults_only:
        return 0
    rows = [r for label in size["STUDIES"] for r in study(label, size, data, base)]
    best = next(r for r in rows if r["study"] == "24" and r["budget"] == max(size["BUDGETS"]) and r["method"] == "gradient")
    jaxfdi.io.save_params(out / "tuned_params.json", best["sim_params"], source="experiments/coupled_tuning.py: study 24, gradient, large budget, calibrated")
    jaxfdi.io.save_json(out / "gap.json", threshold_gap(size, data, dict(defaults=base, tuned=best["sim_params"])))
    for r in rows:
        r.pop("delays"), r.pop("sim_params")
    result = dict(cpu=platform.processor() or platform.machine(), sizes=size, batch=BATCH, seeds=SEEDS, fa_target=FA_TARGET, box=BOX, rows=rows)
    result["seconds"] = time.perf_counter() - t0
    jaxfdi.io.save_json(out / "results.json", result)
    jaxfdi.io.save_text(out / "table.md", table(rows, start))
    print(table(rows, start))
    print(f"done in {result['seconds']:.0f} s; {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
