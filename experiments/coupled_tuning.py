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

Two protocols for the fault-free runs that set the objective's thresholds. "one pool": every
evaluation on the tuning batch's own ``TUNE_FREE`` runs (a deterministic objective; the second
study's protocol, where every tuner cut the margins those 256 runs did not need and lost to the
defaults on held-out runs). "fresh": evaluation ``i`` on the ``i``-th fresh pool of
``TUNE_FREE`` runs joined by an active set, each joint's ``ACTIVE_PER_JOINT`` hardest runs seen
so far (``FreshPools``; the same stream of pools for every method): a margin cut where one pool
saw no tail event meets one in the next, and the runs that did stay in the max.

Equal budget. A budget is a number of forward objective evaluations on the tuning batch (each
simulates its ``(TUNE_FAULTY + TUNE_FREE) x TUNE_STEPS`` scenario-steps). Any other evaluation
is charged its measured wall-clock ratio to that one on this machine (``measure_cost``: a
gradient step, or a fresh-pool evaluation, which runs the pool and the active set forward and
then the faulty runs with the pool's tail runs), so Adam gets ``budget / ratio`` steps. Methods:
Adam (optax) from the defaults, cosine-decayed step 0.1; random search, uniform in a box of
+-``BOX`` around the defaults in the tuner's unconstrained coordinates (``tuning.to_log``); a
grid over one shared offset per parameter group (every joint moved together; ``n`` points per
axis, the largest ``n^groups`` within the budget: with the 8 groups of study "24" both budgets
allow one point per axis, so its grid is the defaults); CMA-ES (``cmaes``) from the defaults
with step ``0.5`` inside the box; Optuna's TPE sampler in the box, the defaults its first
trial. On one pool each method's result is its best evaluated point. On fresh pools values of
different pools do not compare: Adam's result is its last point, a derivative-free method's its
best value; both then spend one evaluation on their result's value on the tuning objective.
Two budgets, 10 evaluations and ten times that; the derivative-free methods on fresh pools at
the large one only.

Outputs in ``experiments/results/coupled_tuning/``: ``defaults.json`` (the calibrated defaults'
row: the start every method shares; ``--defaults-only`` writes it alone), ``gap.json`` (each joint's
largest healthy peak of the objective's fault-free pool against the calibration's, for the
defaults and the shipped result; ``--gap-only``), ``results.json`` (every row, the budgets,
seconds, the CPU; per row the method's values in order), ``table.md``, ``checks.json`` (``checks``: the CMA-ES control on fresh pools and a
second fault-free batch for the shipped result's false alarms; ``--checks-only``),
``tuned_params.json`` (the result of Adam on fresh
pools, study "24", the large budget, calibrated: ``jaxfdi.io.load_params``). ``--quick`` runs every
step at a tiny size (the test suite's check that the path works; its numbers mean nothing).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import platform
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.flatten_util import ravel_pytree

import jaxfdi
from jaxfdi import tuning
from jaxfdi.cli.stopping import run_steps
from jaxfdi.seeds import stream_seed
from jaxfdi.sim.devices import scan_options, scenario_mesh, shard_scenarios
from jaxfdi.sim.run import cast_floats
from jaxfdi.tuning.baselines import hard_statistics

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "experiments" / "results" / "coupled_tuning"
BATCH = dict(plant="rigid", mismatch=0.05, com_mismatch=0.05, encoder_noise=2e-4, min_move=0.3, onset_range=(0.1, 0.8))
SEEDS = dict(tune=101, calibration=202, heldout=303, random=404, cmaes=505, tpe=606, second=707)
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
        SECOND_FREE=8192,
        STEPS=3000,
        MOVES=(1.0, 2.0),
        BUDGETS=(10, 100),
        STUDIES=("24", "6"),
    ),
    quick=dict(  # one shape for every batch and horizon: each program compiles once
        TUNE_FAULTY=8,
        TUNE_FREE=6,  # the tail's size (2 runs per joint): the value on the pool and on a tail share a program
        TUNE_STEPS=400,
        TUNE_MOVES=(0.2, 0.3),
        CAL_RUNS=8,
        HELD_FAULTY=8,
        HELD_FREE=8,
        SECOND_FREE=8,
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


def batches(size: dict) -> dict:
    """The study's batches: ``tune`` (faulty, fault-free), ``calibration`` (fault-free),
    ``heldout`` (faulty, fault-free), each from its own seed."""
    return dict(
        tune=batch(size["TUNE_FAULTY"], size["TUNE_FREE"], SEEDS["tune"], size["TUNE_MOVES"]),
        calibration=batch(0, size["CAL_RUNS"], SEEDS["calibration"], size["MOVES"])[1],
        heldout=batch(size["HELD_FAULTY"], size["HELD_FREE"], SEEDS["heldout"], size["MOVES"]),
    )


def lanes_ready(sc):
    """A scenario batch as the objective takes it: float32, uint32 seeds."""
    return jaxfdi.sim.prepare_batch(jaxfdi.Arm(), jaxfdi.default_params(generator="torque"), sc, 10, jnp.float32)[1]


@dataclasses.dataclass
class Problem:
    """The tuning objective of one study in the tuner's unconstrained coordinates ``x`` (flat),
    and the compiled pieces the methods evaluate it with (``make_problem``)."""

    base: jaxfdi.SimParams
    trainable: tuple
    x0: np.ndarray
    unravel: object
    value: object  # x -> objective (ms) on the objective's own pool: one forward pass
    peaks: object  # (x, pool) -> healthy window peaks (R, J) of a prepared fault-free pool
    value_tail: object  # (x, tail rows) -> objective, forward
    grad_tail: object  # (x, tail rows) -> (objective, gradient)
    free: object  # the objective's fault-free pool, prepared and spread
    fresh: object  # i -> the i-th fresh fault-free pool, prepared
    cost: dict = dataclasses.field(default_factory=dict)  # protocol -> measured seconds per evaluation / value's

    def evaluate(self, x) -> float:
        v = float(self.value(jnp.asarray(x, jnp.float32)))
        return v if np.isfinite(v) else float("inf")

    def tail(self, x, pool):
        """Each joint's 2 runs of largest healthy peak in ``pool`` at ``x`` (``tuning.tail_runs``):
        the runs that carry the ``"max"`` rule's value and gradient."""
        return spread(rows_of(pool, tuning.tail_runs(self.peaks(x, pool), 2)))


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


def concat(a, b):
    """Two prepared scenario batches as one (rows of ``a``, then ``b``)."""
    n_a, n_b = a.theta_start.shape[0], b.theta_start.shape[0]
    return jax.tree_util.tree_map(
        lambda u, v: jnp.concatenate([jnp.asarray(u), jnp.asarray(v)], 0) if np.ndim(u) and np.shape(u)[0] == n_a and np.shape(v)[0] == n_b else u, a, b
    )


def make_problem(base, trainable, faulty, free, n_steps: int, fresh) -> Problem:
    """The objective: ``tuning.objective`` with the ``"max"`` threshold rule on a fault-free
    pool. A value on the objective's own pool ``free`` is one forward pass over the faulty runs
    and the pool (the simulator's layout). Any pool's value or gradient first finds its tail
    runs forward (``Problem.tail``) and then simulates, or differentiates through, the faulty
    runs and those alone: the same value, and the exact gradient of the max, at the cost of
    ``TUNE_FAULTY + 2 J`` runs. ``fresh(i)`` draws the ``i``-th fresh pool (``FreshPools``)."""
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

    def peaks(x, pool):
        return tuning.window_peaks(tuning.from_log(base32, log_params(x)), pool, n_steps)

    # the value on the objective's own pool is the same program with the whole pool as its
    # "tail" (the max of all its runs): one compile where the pool has the tail's size
    value_tail = jax.jit(lambda x, tail: f(x, tail, tuning.FORWARD), compiler_options=options(tuning.FORWARD))
    return Problem(
        base,
        trainable,
        np.asarray(x0),
        unravel,
        value=lambda x: value_tail(x, free),
        peaks=peaks,
        value_tail=value_tail,
        grad_tail=jax.jit(jax.value_and_grad(lambda x, tail: f(x, tail, tuning.GRADIENT)), compiler_options=options(tuning.GRADIENT)),
        free=free,
        fresh=functools.cache(lambda i: lanes_ready(fresh(i))),  # every fresh-pool method meets the same stream of pools
    )


ACTIVE_PER_JOINT = 22  # fault-free runs a fresh-pool method keeps per joint: the hardest it has seen


class FreshPools:
    """The fault-free pools of a fresh-pool method: evaluation ``i`` sets the thresholds by the
    ``"max"`` rule on the ``i``-th fresh pool of ``TUNE_FREE`` runs (the objective's own pool at
    ``i = 0``) joined by the active set, each joint's ``ACTIVE_PER_JOINT`` hardest runs seen so
    far (at the points evaluated). Over ``n`` evaluations a method meets ``n x TUNE_FREE``
    distinct fault-free runs instead of one pool's: a margin cut where one pool saw no tail
    event meets one in the next pool, and the runs that did stay in the max."""

    def __init__(self, problem: Problem):
        self.problem, self.i = problem, 0
        n_joints = problem.free.theta_start.shape[-1]
        self.active = rows_of(problem.free, np.arange(ACTIVE_PER_JOINT * n_joints))  # step 0: the pool's own rows, no change to its max

    def tail(self, x, same_pool: bool = False):
        """The tail runs at ``x`` on the next pool (``same_pool``: the last one again, joined by
        the active set as it is now); the active set moved on."""
        p = self.problem
        i = self.i - 1 if same_pool and self.i else self.i
        pool = spread(concat(p.free if i == 0 else p.fresh(i), self.active))
        peaks = p.peaks(x, pool)
        self.active, self.i = rows_of(pool, tuning.tail_runs(peaks, ACTIVE_PER_JOINT)), i + 1
        return spread(rows_of(pool, tuning.tail_runs(peaks, 2)))

    def evaluate(self, x, same_pool: bool = False) -> float:
        x = jnp.asarray(x, jnp.float32)
        v = float(self.problem.value_tail(x, self.tail(x, same_pool)))
        return v if np.isfinite(v) else float("inf")


def measure_cost(problem: Problem, repeats: int = 3) -> dict:
    """Wall-clock seconds of one evaluation of each protocol over a forward evaluation of the
    objective (every program compiled first; a fresh pool's drawing on the host is not
    simulated work and is left out: evaluation 0 uses the objective's own pool)."""
    x = jnp.asarray(problem.x0, jnp.float32)
    protocols = dict(
        value=lambda: problem.value(x),
        gradient_one_pool=lambda: problem.grad_tail(x, problem.tail(x, problem.free)),
        gradient_fresh=lambda: problem.grad_tail(x, FreshPools(problem).tail(x)),
        forward_fresh=lambda: problem.value_tail(x, FreshPools(problem).tail(x)),
    )
    times = {}
    for name, fn in protocols.items():
        jax.block_until_ready(fn())
        t0 = time.perf_counter()
        for _ in range(repeats):
            jax.block_until_ready(fn())
        times[name] = (time.perf_counter() - t0) / repeats
    return {name: t / times["value"] for name, t in times.items() if name != "value"}


def run_gradient(problem: Problem, budget: int, fresh: bool) -> dict:
    """Adam from the defaults, ``budget / cost`` steps (cosine-decayed step 0.1).

    ``fresh``: each step's thresholds come from ``FreshPools``, and the result is the last point
    (the values of different pools do not compare), with its value on the objective (one more
    forward evaluation). Else every step differentiates the objective itself, and the result is
    the best point visited."""
    cost = problem.cost["gradient_fresh" if fresh else "gradient_one_pool"]
    steps = max(1, int((budget - fresh) / cost))
    opt = optax.adam(optax.cosine_decay_schedule(0.1, steps, alpha=0.1))
    x = jnp.asarray(problem.x0, jnp.float32)
    state = opt.init(x)
    best, history = (float("inf"), problem.x0), []
    pools = FreshPools(problem) if fresh else None
    for _ in range(steps):
        v, g = problem.grad_tail(x, pools.tail(x) if fresh else problem.tail(x, problem.free))
        v = float(v)
        history.append(v)
        if not fresh and np.isfinite(v) and v < best[0]:
            best = (v, np.asarray(x))
        if not np.all(np.isfinite(np.asarray(g))):
            break
        # the gradient comes back replicated over the devices: through the host, x stays on the
        # default device as at the start, so no program compiles again for another placement
        updates, state = opt.update(jnp.asarray(np.asarray(g)), state)
        x = optax.apply_updates(x, updates)
    if fresh:
        best = (problem.evaluate(x), np.asarray(x))
    return dict(x=best[1], value=best[0], evaluations=len(history), budget_spent=len(history) * cost + fresh, history=history)


def run_points(evaluate, x0, points) -> dict:
    """Evaluates ``points`` in order; the best one."""
    best, history = (float("inf"), x0), []
    for x in points:
        v = evaluate(x)
        history.append(v)
        if v < best[0]:
            best = (v, np.asarray(x))
    return dict(x=best[1], value=best[0], evaluations=len(history), history=history)


def random_points(x0, n: int, seed: int):
    rng = np.random.default_rng(seed)
    return [x0 + rng.uniform(-BOX, BOX, x0.shape) for _ in range(n)]


def grid_points(problem: Problem, n_evals: int) -> list:
    """One shared offset per parameter group (every joint of the group moved together)."""
    groups = len(problem.trainable)
    n = max(1, int(np.floor(n_evals ** (1.0 / groups) + 1e-9)))
    axis = np.linspace(-BOX, BOX, n) if n > 1 else np.zeros(1)
    sizes = [np.size(problem.unravel(problem.x0)[k]) for k in problem.trainable]
    mesh = np.stack(np.meshgrid(*([axis] * groups), indexing="ij"), -1).reshape(-1, groups)
    return [problem.x0 + np.repeat(offset, sizes) for offset in mesh]


def run_cmaes(evaluate, x0, n: int, seed: int, per_generation: bool = False) -> dict:
    """CMA-ES from ``x0`` for ``n`` evaluations; the best point, and ``mean``, the distribution's
    final mean. ``per_generation``: ``evaluate(x, same_pool)`` is told whether ``x`` is not the
    first candidate of its generation (``FreshPools.evaluate``: one pool per generation)."""
    from cmaes import CMA

    bounds = np.stack([x0 - BOX, x0 + BOX], -1)
    es = CMA(mean=x0.astype(np.float64), sigma=0.5, bounds=bounds, seed=seed)
    best, history = (float("inf"), x0), []
    while len(history) < n:
        told = []
        for k in range(es.population_size):
            x = es.ask()
            v = (evaluate(x, k > 0) if per_generation else evaluate(x)) if len(history) < n else float("inf")
            history.append(v)
            if v < best[0]:
                best = (v, np.asarray(x))
            told.append((x, v if np.isfinite(v) else 1e9))
        es.tell(told)
    return dict(x=best[1], value=best[0], evaluations=min(len(history), n), history=history[:n], mean=np.asarray(es.mean))


def run_cmaes_generations(problem: Problem, budget: int, seed: int) -> dict:
    """CMA-ES on fresh pools the way its ranking needs them: one fresh pool per generation, every
    candidate of a generation on it, the result the distribution's final mean (its value on the
    objective: one more evaluation). The control run of ``--checks``: does the fresh-pool
    protocol alone, without a gradient, reach what Adam on fresh pools does?"""
    cost = problem.cost["forward_fresh"]
    res = run_cmaes(FreshPools(problem).evaluate, problem.x0, max(1, int((budget - 1) / cost)), seed, per_generation=True)
    x = res["mean"]
    return dict(x=x, value=problem.evaluate(x), evaluations=res["evaluations"], budget_spent=res["evaluations"] * cost + 1, history=res["history"])


def run_tpe(evaluate, x0, n: int, seed: int) -> dict:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(sampler=optuna.samplers.TPESampler(seed=seed))
    lo, hi = x0 - BOX, x0 + BOX
    history = []

    def objective(trial):
        x = np.array([trial.suggest_float(f"x{i}", lo[i], hi[i]) for i in range(x0.size)])
        v = evaluate(x)
        history.append(v)
        return v if np.isfinite(v) else 1e9

    study.enqueue_trial({f"x{i}": float(v) for i, v in enumerate(x0)})  # the defaults first, as the others start there
    study.optimize(objective, n_trials=n)
    x = np.array([study.best_params[f"x{i}"] for i in range(x0.size)])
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


# (method, protocol): "fresh" evaluates on ``FreshPools``, "one pool" on the objective's own pool
METHODS = (
    ("gradient", "fresh"),
    ("gradient", "one pool"),
    ("random", "one pool"),
    ("grid", "one pool"),
    ("cmaes", "one pool"),
    ("tpe", "one pool"),
    ("random", "fresh"),
    ("cmaes", "fresh"),
    ("tpe", "fresh"),
)
REFERENCE = ("gradient", "fresh")  # the method every paired difference is taken against

# the statistics of a row beside hard_statistics' (docs/metrics.md, "The coupled-arm tuning study")
ROW_COLUMNS = (
    "protocol",
    "objective_ms",
    "evaluations",
    "budget_spent",
    "scenario_steps",
    "history",
    "isolated_all",
    "supervised_false_alarm_rate",
    "supervised_excess_le_1mm",
    "supervised_reachable_isolated",
    "paired_vs_gradient",
)


def run_method(name: str, protocol: str, problem: Problem, budget: int) -> dict:
    """One method at ``budget`` evaluations' worth of simulated work (``Problem.cost``). A
    derivative-free method on fresh pools spends one evaluation on its result's value on the
    objective (its own values come from different pools), as the gradient on fresh pools does."""
    fresh = protocol == "fresh"
    if name == "gradient":
        return run_gradient(problem, budget, fresh)
    cost = problem.cost["forward_fresh"] if fresh else 1.0
    n = max(1, int((budget - fresh) / cost))
    evaluate = FreshPools(problem).evaluate if fresh else problem.evaluate
    seed = SEEDS.get(name, 0)
    if name == "random":
        res = run_points(evaluate, problem.x0, random_points(problem.x0, n, seed))
    elif name == "grid":
        res = run_points(evaluate, problem.x0, grid_points(problem, n))
    elif name == "cmaes":
        res = run_cmaes(evaluate, problem.x0, n, seed)
    else:
        res = run_tpe(evaluate, problem.x0, n, seed)
    if fresh:
        res["value"] = problem.evaluate(res["x"])
    return res | dict(budget_spent=res["evaluations"] * cost + fresh)


def study_problem(label: str, size: dict, data: dict, base, steps=None) -> Problem:
    """Study ``label``'s ``Problem``, its evaluation costs measured (``steps``: kept as the step
    ``cost_LABEL``, so a resumed run gives its remaining methods the budgets of the run it
    continues); fresh pool ``i`` drawn like the tuning batch's fault-free runs from its own seed."""

    def fresh(i):
        return batch(0, size["TUNE_FREE"], stream_seed(SEEDS["tune"], "evaluation_fault_free", i), size["TUNE_MOVES"])[1]

    problem = make_problem(base, STUDIES[label], *data["tune"], size["TUNE_STEPS"], fresh)
    problem.cost = measure_cost(problem) if steps is None else steps(f"cost_{label}", lambda: measure_cost(problem))
    return problem


def study(label: str, size: dict, data: dict, base, steps) -> tuple[list, Problem]:
    """Every method at both budgets on study ``label``: rows with the held-out statistics, and the
    study's ``Problem`` (its compiled programs, for ``checks``). Each row is a step of ``steps``
    (``jaxfdi.steps.StepStore``): the method's run, its calibrated thresholds and its held-out
    statistics, kept as soon as it is finished."""
    problem = study_problem(label, size, data, base, steps)
    print(
        f"study {label}: {problem.x0.size} numbers, evaluation cost in forward ones: " + ", ".join(f"{k} {v:.2f}" for k, v in problem.cost.items()), flush=True
    )
    rows = []
    for budget in size["BUDGETS"]:
        for name, protocol in METHODS:
            if protocol == "fresh" and name != REFERENCE[0] and budget != max(size["BUDGETS"]):
                continue

            def row(name=name, protocol=protocol, budget=budget):
                t0 = time.perf_counter()
                res = run_method(name, protocol, problem, budget)
                seconds = time.perf_counter() - t0
                params = calibrated(tuned_params(problem, res["x"], base.detector.threshold), data["calibration"], size["STEPS"])
                return dict(res=res, seconds=seconds, threshold=np.asarray(params.detector.threshold), **held_out(params, *data["heldout"], size["STEPS"]))

            kept = steps(f"row_{label}_{budget}_{name}_{protocol.replace(' ', '_')}", row)
            res, seconds, ev = kept["res"], kept["seconds"], kept
            params = tuning.with_threshold(tuned_params(problem, res["x"], base.detector.threshold), kept["threshold"])
            rows.append(
                dict(
                    study=label,
                    budget=budget,
                    method=name,
                    protocol=protocol,
                    objective_ms=res["value"],
                    evaluations=res["evaluations"],
                    budget_spent=res["budget_spent"],
                    scenario_steps=res["budget_spent"] * (size["TUNE_FAULTY"] + size["TUNE_FREE"]) * size["TUNE_STEPS"],
                    seconds=seconds,
                    history=res["history"],
                    params=jaxfdi.io.params_to_dict(params),
                    sim_params=params,
                    stats=ev["stats"],
                    delays=ev["delays"],
                )
            )
            s = ev["stats"]
            print(
                f"  budget {budget:4d} {name:8s} {protocol:8s}: objective {res['value']:8.2f} ms, held-out isolated {s['isolated_all']:.4f}, "
                f"delay {s['isolation_delay_mean_ms']:.1f} / {s['isolation_delay_p95_ms']:.1f} ms, FA {s['false_alarms_fault_free']}/{s['n_fault_free']} ({seconds:.0f} s)",
                flush=True,
            )
    for budget in size["BUDGETS"]:
        ref = next(r for r in rows if r["budget"] == budget and (r["method"], r["protocol"]) == REFERENCE)
        for r in rows:
            if r["budget"] == budget:
                r["paired_vs_gradient"] = paired(r["delays"], ref["delays"])
    return rows, problem


def table(rows: list, start: dict | None = None) -> str:
    head = "| study | budget | method | fault-free pools | objective (ms) | held-out isolated | delay mean / p95 (ms) | false alarms (fault-free) | minus gradient, 95 % CI (ms) | seconds |"
    lines = [head, "|" + "---|" * 10]
    if start is not None:
        s = start["stats"]
        lines.append(
            f"| - | 0 | defaults | - | - | {100 * s['isolated_all']:.2f} % | {s['isolation_delay_mean_ms']:.1f} / {s['isolation_delay_p95_ms']:.1f} | "
            f"{s['false_alarms_fault_free']} / {s['n_fault_free']} | - | - |"
        )
    for r in rows:
        s, p = r["stats"], r["paired_vs_gradient"]
        ci = "-" if (r["method"], r["protocol"]) == REFERENCE else f"{p['mean_ms']:+.2f} [{p['ci95_ms'][0]:+.2f}, {p['ci95_ms'][1]:+.2f}]"
        lines.append(
            f"| {r['study']} | {r['budget']} | {r['method']} | {r['protocol']} | {r['objective_ms']:.2f} | {100 * s['isolated_all']:.2f} % | "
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


def checks(size: dict, data: dict, base, shipped, problem: Problem | None = None) -> dict:
    """Two checks of the shipped result (``checks.json``; ``--checks-only`` runs them alone):

    - ``control``: CMA-ES on fresh pools the way its ranking needs them
      (``run_cmaes_generations``), study "24", the large budget, judged like every row and
      paired against the shipped result: whether the fresh pools alone, without a gradient,
      get there;
    - ``second_fault_free``: the false alarms of the shipped params and of the calibrated
      defaults on a second batch of ``SECOND_FREE`` fault-free runs (its own seed, used for
      nothing else): 2048 held-out runs resolve a rate of 1/1000 only to about +-70 %.

    ``problem``: study "24"'s, when the study ran in this process (else built here)."""
    problem = study_problem("24", size, data, base) if problem is None else problem
    t0 = time.perf_counter()
    res = run_cmaes_generations(problem, max(size["BUDGETS"]), SEEDS["cmaes"])
    seconds = time.perf_counter() - t0
    params = calibrated(tuned_params(problem, res["x"], base.detector.threshold), data["calibration"], size["STEPS"])
    ev, ref = held_out(params, *data["heldout"], size["STEPS"]), held_out(shipped, *data["heldout"], size["STEPS"])
    control = dict(
        study="24",
        budget=max(size["BUDGETS"]),
        method="cmaes",
        protocol="fresh per generation",
        objective_ms=res["value"],
        evaluations=res["evaluations"],
        budget_spent=res["budget_spent"],
        seconds=seconds,
        history=res["history"],
        params=jaxfdi.io.params_to_dict(params),
        stats=ev["stats"],
        paired_vs_gradient=paired(ev["delays"], ref["delays"]),
    )
    second = batch(0, size["SECOND_FREE"], SEEDS["second"], size["MOVES"])[1]
    fa = {}
    for name, prm in (("shipped", shipped), ("defaults", calibrated(base, data["calibration"], size["STEPS"]))):
        alarms = np.asarray(jax.device_get(jaxfdi.simulate(second, params=prm, n_steps=size["STEPS"]).false_alarm))
        fa[name] = dict(false_alarms=int(alarms.sum()), runs=int(alarms.size), rate=float(alarms.mean()))
    return dict(cost=problem.cost, control=control, second_fault_free=fa)


def report_checks(c: dict) -> dict:
    """Prints the checks' figures; returns them."""
    s, p = c["control"]["stats"], c["control"]["paired_vs_gradient"]
    print(
        f"control (cmaes, fresh pool per generation): delay {s['isolation_delay_mean_ms']:.1f} / {s['isolation_delay_p95_ms']:.1f} ms, "
        f"FA {s['false_alarms_fault_free']}/{s['n_fault_free']}, minus gradient {p['mean_ms']:+.2f} [{p['ci95_ms'][0]:+.2f}, {p['ci95_ms'][1]:+.2f}] ms",
        flush=True,
    )
    for name, f in c["second_fault_free"].items():
        print(f"second fault-free batch, {name}: {f['false_alarms']} / {f['runs']} false alarms", flush=True)
    return c


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(OUT), help="results folder")
    ap.add_argument("--quick", action="store_true", help="every step at a tiny size (a check that the path runs)")
    ap.add_argument("--defaults-only", action="store_true", help="only the calibrated defaults' row (defaults.json)")
    ap.add_argument("--gap-only", action="store_true", help="only the threshold gap of the defaults and tuned_params.json (gap.json)")
    ap.add_argument("--checks-only", action="store_true", help="only the checks of tuned_params.json (checks.json)")
    ap.add_argument("--resume", action="store_true", help="continue a stopped or killed run from the steps it finished (DIR/steps)")
    args = ap.parse_args(argv)
    jaxfdi.configure_cpu()  # one JAX device per core (before JAX starts): every program uses them all
    jaxfdi.enable_compilation_cache()  # a resumed or repeated run reads its programs back
    size = SIZES["quick" if args.quick else "full"]
    out = Path(args.out)
    t0 = time.perf_counter()
    base = jaxfdi.default_params(generator="torque")
    if args.gap_only or args.checks_only or args.defaults_only:
        data = batches(size)
    if args.gap_only:
        tuned = jaxfdi.io.load_params(out / "tuned_params.json")
        jaxfdi.io.save_json(out / "gap.json", threshold_gap(size, data, dict(defaults=base, tuned=tuned)))
        return 0
    if args.checks_only:
        jaxfdi.io.save_json(out / "checks.json", report_checks(checks(size, data, base, jaxfdi.io.load_params(out / "tuned_params.json"))))
        return 0
    if args.defaults_only:
        start = defaults_row(size, data, base)
        jaxfdi.io.save_json(out / "defaults.json", start)
        print_defaults(start)
        return 0

    def run(steps):
        data = batches(size)  # drawn once the steps folder is accepted: a refusal is quick
        start = steps("defaults", lambda: defaults_row(size, data, base))
        jaxfdi.io.save_json(out / "defaults.json", start)
        print_defaults(start)
        studies = {label: study(label, size, data, base, steps) for label in size["STUDIES"]}
        rows = [r for label in size["STUDIES"] for r in studies[label][0]]
        best = next(r for r in rows if r["study"] == "24" and r["budget"] == max(size["BUDGETS"]) and (r["method"], r["protocol"]) == REFERENCE)
        jaxfdi.io.save_params(
            out / "tuned_params.json", best["sim_params"], source="experiments/coupled_tuning.py: study 24, gradient on fresh pools, large budget, calibrated"
        )
        jaxfdi.io.save_json(out / "gap.json", steps("gap", lambda: threshold_gap(size, data, dict(defaults=base, tuned=best["sim_params"]))))
        jaxfdi.io.save_json(out / "checks.json", report_checks(steps("checks", lambda: checks(size, data, base, best["sim_params"], studies["24"][1]))))
        for r in rows:
            r.pop("delays"), r.pop("sim_params")
        result = dict(cpu=platform.processor() or platform.machine(), sizes=size, batch=BATCH, seeds=SEEDS, fa_target=FA_TARGET, box=BOX, rows=rows)
        result["seconds"] = time.perf_counter() - t0
        jaxfdi.io.save_json(out / "results.json", result)
        jaxfdi.io.save_text(out / "table.md", table(rows, start))
        print(table(rows, start))
        print(f"done in {result['seconds']:.0f} s; {out}")

    return run_steps(run, out / "steps", identity(size), args.resume, sys.argv[1:] if argv is None else argv, "experiments/coupled_tuning.py")


def identity(size: dict) -> dict:
    """What fixes the study's results, for its steps folder: a resumed run with other settings,
    another JAX or another device count is refused (``jaxfdi.steps``)."""
    return dict(
        sizes=size,
        batch=BATCH,
        seeds=SEEDS,
        fa_target=FA_TARGET,
        box=BOX,
        temperature=TEMPERATURE,
        studies=STUDIES,
        active_per_joint=ACTIVE_PER_JOINT,
        methods=METHODS,
        jax=jax.__version__,
        devices=len(jax.local_devices()),
    )


def print_defaults(start: dict) -> None:
    s = start["stats"]
    print(
        f"defaults: held-out isolated {s['isolated_all']:.4f}, delay {s['isolation_delay_mean_ms']:.1f} / {s['isolation_delay_p95_ms']:.1f} ms, FA {s['false_alarms_fault_free']}/{s['n_fault_free']}",
        flush=True,
    )


if __name__ == "__main__":
    raise SystemExit(main())
