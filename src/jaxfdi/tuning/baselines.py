"""Hard evaluation of gains (held-out batches, statistics, a score) and the baselines the
gradient tuner is compared with: random and grid search at equal work.
"""

from __future__ import annotations

import time

import jax
import numpy as np

from jaxfdi.batching import Progress
from jaxfdi.core.arm import Arm
from jaxfdi.core.faults import all_fault_matrices
from jaxfdi.seeds import stream_seed
from jaxfdi.sim.params import SimParams
from jaxfdi.sim.records import Scenario
from jaxfdi.sim.run import simulate
from jaxfdi.sim.scenarios import sample_scenarios
from jaxfdi.tuning.calibrate import fault_free_runs
from jaxfdi.tuning.params import with_gains
from jaxfdi.tuning.stability import default_radius, loop_radii


def evaluation_batches(
    n_faulty: int, n_fault_free: int, *, seed: int = 12345, arm: Arm | None = None, mismatch: float = 0.05, encoder_noise: float = 2e-4, plant: str = "servo"
):
    """Held-out batches: ``(faulty, fault_free)`` scenarios. The faulty batch cycles through
    the ``2**J - 1`` non-zero binary fault matrices; the fault-free one has noise and
    mismatch like the rest; ``plant`` as ``sample_scenarios``."""

    arm = Arm() if arm is None else arm
    faults = all_fault_matrices(arm.n_joints)[1:]
    kw = dict(arm=arm, mismatch=mismatch, encoder_noise=encoder_noise, plant=plant)
    faulty = sample_scenarios(n_faulty, seed=stream_seed(seed, "evaluation_faulty"), faults=faults, **kw)
    free = fault_free_runs(n_fault_free, seed=stream_seed(seed, "evaluation_fault_free"), **kw)
    return faulty, free


def hard_statistics(m_faulty, m_free) -> dict:
    """Hard-threshold statistics from ``Metrics`` of a faulty and a fault-free batch.

    Delays in ms: isolation delay (``Metrics.isolation_delay``, correctly isolated runs)
    and detection delay (detected runs), mean and 95th percentile; ``false_alarm_rate`` on
    the fault-free runs, ``false_alarm_rate_faulty`` (an alarm before onset or on a healthy
    joint of a faulty run); ``missed`` excited faults without alarm; isolation accuracy over
    detectable faulty runs.
    """
    g = lambda m, k: np.asarray(getattr(m, k))  # noqa: E731
    detectable = g(m_faulty, "excited").any(-1)  # excited faulty joints (Metrics.excited)
    # a run whose faulty joints were never excited has no isolation delay (summarize gives
    # -inf there when an unexcited faulty joint alarmed): only detectable runs count
    iso = g(m_faulty, "isolation_delay")[g(m_faulty, "isolation_correct") & detectable] * 1e3
    det = g(m_faulty, "detection_delay")[g(m_faulty, "detected") & detectable] * 1e3
    fa_free = g(m_free, "false_alarm")
    stat = lambda x, f: float(f(x)) if x.size else float("nan")  # noqa: E731
    return dict(
        n_faulty=int(detectable.size),
        n_fault_free=int(fa_free.size),
        isolation_delay_mean_ms=stat(iso, np.mean),
        isolation_delay_p95_ms=stat(iso, lambda x: np.percentile(x, 95)),
        detection_delay_mean_ms=stat(det, np.mean),
        detection_delay_p95_ms=stat(det, lambda x: np.percentile(x, 95)),
        isolation_accuracy=float(np.sum(g(m_faulty, "isolation_correct") & detectable) / max(int(detectable.sum()), 1)),
        false_alarms_fault_free=int(fa_free.sum()),
        false_alarm_rate=float(fa_free.mean()),
        false_alarm_rate_faulty=float(g(m_faulty, "false_alarm").mean()),
        missed=int(g(m_faulty, "missed").sum()),
        undetectable=int(g(m_faulty, "undetectable").sum()),
        marginal=int(g(m_faulty, "marginal").sum()),
    )


def hard_score(metrics, n_steps: int, dt: float) -> float:
    """Search criterion on hard metrics of one mixed batch: mean isolation delay in ms of the
    detectable faulty runs, a run not correctly isolated costing the whole horizon; ``inf``
    when any run raised a false alarm."""
    m = {k: np.asarray(v) for k, v in vars(metrics).items()}
    if m["false_alarm"].any():
        return float("inf")
    detectable = m["excited"].any(-1)
    delay = np.where(m["isolation_correct"], m["isolation_delay"], n_steps * dt) * 1e3
    return float(delay[detectable].mean()) if detectable.any() else float("inf")


def search(
    candidates,
    base: SimParams,
    scenarios: Scenario,
    *,
    n_steps: int = 3000,
    budget: float | None = None,
    radius=None,
    progress: Progress | None = None,
    arm: Arm | None = None,
    max_evaluated: int | None = None,
) -> dict:
    """Evaluates ``candidates`` (an iterable of ``(k_r, k_i, threshold)`` or
    ``(k_r, k_i, threshold, effort_gain)``: without the 4th element ``base``'s adaptive-threshold
    gains stay) with the hard simulator on ``scenarios`` until the iterable, the wall-clock
    ``budget`` (s) or ``max_evaluated`` simulated candidates (a work budget: each costs
    ``B * n_steps`` scenario-steps; skipped ones cost none) runs out.

    Candidates whose observer loop breaks the same bound as the gradient tuner
    (spectral radius ``>= radius``, (J,) or (); default ``default_radius(base)``: stable with
    margin and faster than the plant's PI loop) are skipped without simulating. Returns
    ``dict(params, score, evaluated, skipped, seconds, history)`` for the best ``hard_score``."""
    radius = default_radius(base) if radius is None else np.asarray(radius, np.float64)
    best, best_score, history, skipped = None, float("inf"), [], 0
    start = time.perf_counter()
    for cand in candidates:
        if max_evaluated is not None and len(history) >= max_evaluated:
            break
        k_r, k_i, h = cand[:3]
        a = cand[3] if len(cand) > 3 else None
        p = with_gains(base, k_r, k_i, h, a)
        if np.any(loop_radii(base, p.observer.k_r, p.observer.k_i) >= radius):
            skipped += 1
            if budget is not None and time.perf_counter() - start >= budget:
                break
            continue
        metrics = jax.device_get(simulate(scenarios, arm=arm, params=p, n_steps=n_steps))
        score = hard_score(metrics, n_steps, float(base.dt))
        history.append(
            dict(
                seconds=time.perf_counter() - start,
                score=score,
                k_r=np.asarray(p.observer.k_r, np.float64).tolist(),
                k_i=np.asarray(p.observer.k_i, np.float64).tolist(),
                threshold=np.asarray(p.detector.threshold, np.float64).tolist(),
                effort_gain=np.asarray(p.detector.effort_gain, np.float64).tolist(),
            )
        )
        if score < best_score:
            best, best_score = p, score
        if progress is not None:
            progress(len(history), max_evaluated, dict(best=f"{best_score:.4g}ms"))
        if budget is not None and time.perf_counter() - start >= budget:
            break
    return dict(params=best, score=best_score, evaluated=len(history), skipped=skipped, seconds=time.perf_counter() - start, history=history)


def random_candidates(seed: int, n_joints: int = 3, k_r=(5.0, 2000.0), ratio=(2.0, 40.0), threshold=(0.1, 2.0), effort_gain=None):
    """Endless log-uniform per-joint candidates ``(k_r (J,), k_i (J,), h (J,))``, with
    ``k_i = ratio * k_r`` (``ratio`` in 1/s: where the loop's slowest mode sits); with an
    ``effort_gain`` range ``(lo, hi)`` also a log-uniform per-joint ``a`` (4-tuples)."""
    rng = np.random.default_rng(seed)
    lu = lambda r: np.exp(rng.uniform(np.log(r[0]), np.log(r[1]), n_joints))  # noqa: E731
    while True:
        k = lu(k_r)
        if effort_gain is None:
            yield k, k * lu(ratio), lu(threshold)
        else:
            yield k, k * lu(ratio), lu(threshold), lu(effort_gain)


def grid_candidates(n_per_axis: int, k_r=(5.0, 2000.0), ratio=(2.0, 40.0), threshold=(0.1, 2.0), effort_gain=None):
    """A log-spaced ``n^3`` grid ``(k_r, k_i = ratio k_r, h)``, scalars shared by all joints;
    with an ``effort_gain`` range ``(lo, hi)`` an ``n^4`` grid ``(k_r, k_i, h, a)``."""
    axes = [np.geomspace(lo, hi, n_per_axis) for lo, hi in (k_r, ratio, threshold)]
    if effort_gain is None:
        return [(a, a * b, c) for a in axes[0] for b in axes[1] for c in axes[2]]
    e = np.geomspace(effort_gain[0], effort_gain[1], n_per_axis)
    return [(a, a * b, c, d) for a in axes[0] for b in axes[1] for c in axes[2] for d in e]
