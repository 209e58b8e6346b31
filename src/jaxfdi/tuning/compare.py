"""Residual generators side by side on one held-out batch: the hard statistics of each, the
diagnosis with the gripper, ``k_hat`` where it applies, the cost per step, and the
delay / false-alarm curve as each generator's thresholds sweep.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi._validation import check_nonnegative_int, check_positive_int
from jaxfdi.batching import Progress
from jaxfdi.core.arm import Arm
from jaxfdi.core.diagnosis import output_names
from jaxfdi.plants import PLANTS
from jaxfdi.residuals import ObserverSettings
from jaxfdi.seeds import stream_seed
from jaxfdi.sim.params import SimParams, with_outputs
from jaxfdi.sim.run import prepare_batch, simulate
from jaxfdi.sim.scenarios import sample_scenarios
from jaxfdi.tuning.baselines import evaluation_batches, hard_statistics
from jaxfdi.tuning.calibrate import window_peaks

# threshold factors of the delay / false-alarm curve: h times each
ROC_FACTORS = tuple(np.geomspace(0.5, 4.0, 25).round(6))

# what a candidate's entry holds beside ``hard_statistics`` (docs/metrics.md defines each)
COMPARE_COLUMNS = ("generator", "threshold", "diagnosis_accuracy", "k_hat_error", "ns_per_step", "cost_vs_observer", "curve")


@dataclasses.dataclass(frozen=True)
class CompareConfig:
    """The held-out batch of ``compare_generators`` (checked when built).

    Attributes:
      plant: the real joints, ``"servo"`` or ``"rigid"`` (as ``sample_scenarios``).
      n_faulty: faulty runs, cycling through the ``2**J - 1`` non-zero fault matrices.
      n_fault_free: noisy fault-free runs (half of them with the supervisor's re-plan speeds).
      n_sensor: runs with one sensor fault each (encoder bias, stuck or drift; gripper bias),
        diagnosed with the gripper among the outputs (0: none).
      n_roc: faulty runs recorded for the delay / false-alarm curve (0: no curve).
      n_steps: horizon in samples; seed: the batch's seed (``jaxfdi.seeds`` streams).
      mismatch, encoder_noise: as ``sample_scenarios``.
    """

    plant: str = "servo"
    n_faulty: int = 2048
    n_fault_free: int = 2048
    n_sensor: int = 1024
    n_roc: int = 256
    n_steps: int = 3000
    seed: int = 12345
    mismatch: float = 0.05
    encoder_noise: float = 2e-4

    def __post_init__(self):
        if self.plant not in PLANTS:
            raise ValueError(f"plant must be one of {', '.join(PLANTS)}, got {self.plant!r}")
        for k in ("n_faulty", "n_fault_free", "n_steps"):
            check_positive_int(k, getattr(self, k))
        for k in ("n_sensor", "n_roc"):
            check_nonnegative_int(k, getattr(self, k))


def batches(config: CompareConfig, arm: Arm) -> dict:
    """The held-out scenario batches: ``faulty``, ``fault_free``, ``sensor`` (or None)."""
    kw = dict(arm=arm, mismatch=config.mismatch, encoder_noise=config.encoder_noise, plant=config.plant)
    faulty, free = evaluation_batches(config.n_faulty, config.n_fault_free, seed=config.seed, **kw)
    sensor = None
    if config.n_sensor:
        # the cycle's sensor cases only (no actuator fault): J encoder cases and the gripper's
        only_sensors = np.zeros((1, arm.n_joints))
        sensor = sample_scenarios(config.n_sensor, seed=stream_seed(config.seed, "compare_sensor"), faults=only_sensors, sensor_faults=True, **kw)
        keep = np.flatnonzero(np.arange(config.n_sensor) % (arm.n_joints + 2) != 0)  # drop the fault-free slot of the cycle
        sensor = jax.tree_util.tree_map(lambda x: np.asarray(x)[keep], sensor)
    return dict(faulty=faulty, fault_free=free, sensor=sensor)


def step_cost(params: SimParams, scenarios, config: CompareConfig, arm: Arm, repeats: int = 3) -> float:
    """Wall time per scenario-step in ns of a plain run of ``scenarios`` (compiled first; the
    fastest of ``repeats`` timed runs)."""
    rows = int(np.shape(scenarios.theta_start)[0])
    jax.block_until_ready(simulate(scenarios, arm=arm, params=params, n_steps=config.n_steps).detected)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(simulate(scenarios, arm=arm, params=params, n_steps=config.n_steps).detected)
        best = min(best, time.perf_counter() - t0)
    return best / (rows * config.n_steps) * 1e9


def delay_curve(params: SimParams, faulty, free_peaks: np.ndarray, config: CompareConfig, arm: Arm, factors=ROC_FACTORS) -> dict:
    """Mean isolation delay against the false-alarm rate as the thresholds scale by ``factors``.

    The alarm rule is the detector's (``hold`` consecutive samples of ``s`` above ``h``: the
    window minimum above ``h``), replayed on the recorded statistic of ``faulty`` for each
    ``c h``; the false-alarm rate at ``c h`` is the share of fault-free runs whose peak window
    minimum (``free_peaks`` (R, J)) crosses it on any joint. A run that is not correctly
    isolated counts with the delay to the end of the horizon (so fewer isolations cost delay).
    Returns lists ``factor``, ``false_alarm_rate``, ``delay_ms``, ``isolated`` (share).
    """
    m, traj = simulate(faulty, arm=arm, params=params, n_steps=config.n_steps, record=True)
    stat = np.asarray(traj.stat, np.float64)  # (B, N, J)
    hold = int(np.asarray(params.detector.hold))
    windows = np.lib.stride_tricks.sliding_window_view(stat, hold, axis=1).min(-1)  # (B, N - hold + 1, J): sample n + hold - 1
    dt = float(params.dt)
    onset = np.ceil(np.asarray(faulty.onset) / dt - 1e-9).astype(int)  # first sample at or after t_f
    faulty_joint = (np.asarray(faulty.fault) > 0) & (onset[:, None] < config.n_steps)
    excited = np.asarray(m.excited)
    h = np.asarray(params.detector.threshold, np.float64)
    out = dict(factor=[], false_alarm_rate=[], delay_ms=[], isolated=[])
    horizon = config.n_steps
    for c in factors:
        over = windows > c * h
        first = np.where(over.any(1), over.argmax(1) + hold - 1, horizon)  # (B, J) alarm sample
        alarmed = first < horizon
        # as ``summarize``: an alarm at or after onset, none on a healthy joint, every excited one
        detected = np.any(alarmed & (first >= onset[:, None]), -1)
        correct = detected & ~np.any(alarmed & ~faulty_joint, -1) & np.all(alarmed | ~excited, -1)
        last = np.max(np.where(alarmed & faulty_joint, first, -1), -1)
        delay = np.where(correct, last - onset, horizon - onset) * dt * 1e3
        keep = excited.any(-1)
        out["factor"].append(float(c))
        out["false_alarm_rate"].append(float(np.mean(np.any(free_peaks > c * h, -1))))
        out["delay_ms"].append(float(np.mean(delay[keep])))
        out["isolated"].append(float(np.mean(correct[keep])))
    return out


def fault_free_peaks(params: SimParams, free, config: CompareConfig, arm: Arm, dtype=jnp.float32) -> np.ndarray:
    """Peak window minimum (R, J) of every fault-free run and joint (``window_peaks``)."""
    cast, free, n_steps, _ = prepare_batch(arm, params, free, config.n_steps, dtype)
    return np.asarray(window_peaks(cast, free, n_steps), np.float64)


def diagnosis_outputs(params: SimParams, arm: Arm) -> SimParams:
    """``params`` with every encoder and the gripper among the outputs (fig. 6)."""
    return with_outputs(params, output_names(arm.n_joints))


def compare_generators(
    candidates: dict, config: CompareConfig | None = None, *, arm: Arm | None = None, progress: Progress | None = None, timing: bool = True
) -> dict:
    """Runs every candidate (``{label: SimParams}``) on the same held-out batches.

    Per candidate: ``generator`` (its name), ``hard_statistics`` of the faulty and fault-free
    batches, ``diagnosis_accuracy`` on the sensor-fault runs and the faulty runs with the
    gripper among the outputs (nan without sensor runs), ``k_hat_error`` the mean ``|k_hat -
    1|`` of the isolated blocked joints (nan where the residual is no input-offset estimate),
    ``ns_per_step`` (``step_cost``; with ``timing``), ``curve`` (``delay_curve``; with
    ``n_roc``) and the ``threshold`` used. Returns ``dict(config, candidates)``.
    """
    config = CompareConfig() if config is None else config
    arm = Arm() if arm is None else arm
    if not candidates:
        raise ValueError("compare needs at least one candidate")
    for label, p in candidates.items():
        if not isinstance(p, SimParams):
            raise ValueError(f"candidate {label!r} must be a SimParams, got {type(p).__name__}")
    data = batches(config, arm)
    results = {}
    for i, (label, params) in enumerate(candidates.items()):
        m_faulty = jax.device_get(simulate(data["faulty"], arm=arm, params=params, n_steps=config.n_steps))
        m_free = jax.device_get(simulate(data["fault_free"], arm=arm, params=params, n_steps=config.n_steps))
        stats = hard_statistics(m_faulty, m_free)
        name = params.generator.name
        k_err = float("nan")
        if params.generator.offset_estimate:
            blocked = (np.asarray(data["faulty"].fault) >= 1) & np.asarray(m_faulty.alarm) & np.asarray(m_faulty.isolation_correct)[:, None]
            k = np.asarray(m_faulty.k_hat)[blocked]
            k_err = float(np.nanmean(np.abs(k - 1.0))) if np.isfinite(k).any() else float("nan")
        diag = float("nan")
        if data["sensor"] is not None:
            grip = diagnosis_outputs(params, arm)
            d_sensor = np.asarray(simulate(data["sensor"], arm=arm, params=grip, n_steps=config.n_steps).diagnosis_correct)
            d_faulty = np.asarray(simulate(data["faulty"], arm=arm, params=grip, n_steps=config.n_steps).diagnosis_correct)
            diag = float(np.mean(np.concatenate([d_sensor, d_faulty])))
        entry = dict(generator=name, threshold=np.asarray(params.detector.threshold, np.float64).tolist(), diagnosis_accuracy=diag, k_hat_error=k_err, **stats)
        if timing:
            entry["ns_per_step"] = step_cost(params, data["faulty"], config, arm)
        if config.n_roc:
            roc = jax.tree_util.tree_map(lambda x: np.asarray(x)[: config.n_roc], data["faulty"])
            entry["curve"] = delay_curve(params, roc, fault_free_peaks(params, data["fault_free"], config, arm), config, arm)
        results[label] = entry
        if progress is not None:
            progress(i + 1, len(candidates), dict(candidate=label))
    if timing and ObserverSettings.name in {r["generator"] for r in results.values()}:
        ref = next(r["ns_per_step"] for r in results.values() if r["generator"] == ObserverSettings.name)
        for r in results.values():
            r["cost_vs_observer"] = r["ns_per_step"] / ref
    return dict(config=dataclasses.asdict(config), candidates=results)


def format_comparison(result: dict) -> str:
    """The comparison as a Markdown table (one row per candidate)."""
    rows = [
        "| candidate | false alarms, fault-free | isolated (detectable) | isolation delay mean / p95 | detection delay mean | diagnosis with X_g | k_hat error | ns per step (vs observer) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    f = lambda x, spec, unit="": "n/a" if x is None or not np.isfinite(x) else format(x, spec) + unit  # noqa: E731
    for label, r in result["candidates"].items():
        cost = f(r.get("ns_per_step"), ".0f") + (f" ({r['cost_vs_observer']:.2f}x)" if "cost_vs_observer" in r else "")
        rows.append(
            f"| {label} | {r['false_alarms_fault_free']} / {r['n_fault_free']} | {100 * r['isolation_accuracy']:.1f} % "
            f"| {f(r['isolation_delay_mean_ms'], '.1f')} / {f(r['isolation_delay_p95_ms'], '.1f')} ms | {f(r['detection_delay_mean_ms'], '.1f')} ms "
            f"| {f(100 * r['diagnosis_accuracy'], '.1f', ' %')} | {f(r['k_hat_error'], '.3f')} | {cost} |"
        )
    return "\n".join(rows)
