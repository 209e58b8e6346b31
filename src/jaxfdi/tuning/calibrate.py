"""Empirical false-alarm calibration: fault-free runs that move like the sampler and like the
supervisor's re-plans, their peak window minima, and the quantile thresholds.
"""

from __future__ import annotations

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi._validation import check_positive_int
from jaxfdi.batching import Progress, map_chunks, n_rows, pad_batch
from jaxfdi.compilecache import SavedProgram
from jaxfdi.core.arm import Arm
from jaxfdi.seeds import stream
from jaxfdi.sim.devices import scan_options, scenario_mesh, shard_scenarios
from jaxfdi.sim.params import SimParams
from jaxfdi.sim.records import Scenario
from jaxfdi.sim.run import prepare_batch
from jaxfdi.sim.scenarios import sample_scenarios
from jaxfdi.tuning.surrogate import FORWARD, check_false_alarm_rate, min_calibration_runs, per_joint_rate, surrogate_rollout, tail_factor, tail_threshold

# fault-free runs for the thresholds: half move like ``sample_scenarios`` (1-2 s moves),
# half like the supervisor's re-plans (the longest joint move at a mean speed up to
# ``Supervisor.speed``, at least ``Supervisor.min_duration``): the thresholds must hold for
# every motion the arm is commanded, re-plans included
REPLAN_SPEEDS = (0.5, 2.5)  # rad/s


REPLAN_MIN_DURATION = 0.25  # s


def fault_free_runs(n: int, *, seed: int, arm: Arm | None = None, **sample_kw) -> Scenario:
    """``n`` noisy fault-free scenarios for the thresholds: the even rows as
    ``sample_scenarios``, the odd rows re-timed like the supervisor's re-plan moves
    (duration ``max(REPLAN_MIN_DURATION, max_j |goal_j - start_j| / v)``, ``v ~ U(REPLAN_SPEEDS)``)."""

    arm = Arm() if arm is None else arm
    sc = sample_scenarios(n, seed=seed, arm=arm, faults=np.zeros((1, arm.n_joints)), **sample_kw)
    rng = np.random.default_rng(stream(seed, "replan_speeds"))
    span = np.max(np.abs(np.asarray(sc.theta_goal) - np.asarray(sc.theta_start)), axis=-1)
    fast = np.maximum(REPLAN_MIN_DURATION, span / rng.uniform(*REPLAN_SPEEDS, n))
    return dataclasses.replace(sc, move_duration=np.where(np.arange(n) % 2 == 1, fast, np.asarray(sc.move_duration)))


def window_peaks(params: SimParams, scenarios: Scenario, n_steps: int, *, chunk: int = 8192, progress: Progress | None = None) -> np.ndarray:
    """Per-run peak window minimum ``c = max_n min(s_{n-m+1..n})`` of every joint while
    healthy (V), (B, J): the smallest ``h`` at which the hard rule would raise a false alarm
    on that joint. Forward only, in chunks of ``chunk`` runs (the last one padded, so one
    compilation), sharded over the local devices."""
    hold = int(np.asarray(params.detector.hold))
    devices = jax.local_devices()
    padded, n = pad_batch(scenarios, len(devices))  # every chunk splits evenly over the devices
    size = min(-(-chunk // len(devices)) * len(devices), n_rows(padded))
    mesh = scenario_mesh(devices) if len(devices) > 1 else None
    fn = _peaks_fn(n_steps, hold, tuple(sorted(scan_options(devices, FORWARD.layout).items())))
    peaks = map_chunks(lambda part: fn(params, shard_scenarios(part, mesh) if mesh is not None else part), padded, size, progress=progress)
    return peaks[:n]


@functools.lru_cache(maxsize=8)
def _peaks_fn(n_steps: int, hold: int, options: tuple):
    one = functools.partial(surrogate_rollout, n_steps=n_steps, hold=hold, block=n_steps, features=FORWARD)
    run = jax.vmap(lambda p, sc: one(p, sc, jnp.asarray(1.0, sc.theta_start.dtype)).peak, in_axes=(None, 0))
    return SavedProgram(run, f"tuning.window_peaks{(n_steps, hold)}", options=options)


def calibrate_thresholds(
    params: SimParams,
    *,
    false_alarm_rate: float = 2.5e-4,
    n_runs: int = 65536,
    n_steps: int = 3000,
    seed: int = 0,
    arm: Arm | None = None,
    mismatch: float = 0.05,
    encoder_noise: float = 2e-4,
    dtype=jnp.float32,
    progress: Progress | None = None,
    plant: str = "servo",
) -> dict:
    """Empirical false-alarm calibration of the thresholds for the gains of ``params``
    (``plant``: the real joints of the runs, ``"servo"`` or ``"rigid"`` as ``sample_scenarios``).

    Simulates ``n_runs`` noisy fault-free runs (seed ``seed``), takes each joint's per-run
    peak window minimum (``window_peaks``) and returns ``h_j`` = the ``1 - alpha_j`` sample
    quantile (``method="higher"``: at most ``alpha_j n_runs`` calibration runs exceed it),
    ``alpha_j = per_joint_rate(false_alarm_rate, J)``. Needs ``alpha_j n_runs >= 1``.

    Returns:
      dict ``threshold`` (J,) V, ``exceed`` (J,) calibration runs above it per joint,
      ``false_alarm_rate_calibration`` runs with any joint above it / ``n_runs``,
      ``n_runs``, ``false_alarm_rate`` (the target), ``pool_gumbel_threshold`` (J,) the
      Gumbel moment estimate on the same runs (``tail_threshold``), ``seconds``.
    """

    arm = Arm() if arm is None else arm
    alpha = check_false_alarm_rate(false_alarm_rate)
    n_runs = check_positive_int("calibration n_runs", n_runs)
    if n_runs < min_calibration_runs(alpha, arm.n_joints):
        raise ValueError(
            f"calibration n_runs must be at least {min_calibration_runs(alpha, arm.n_joints)} for false_alarm_rate {alpha:g} (one run above the threshold per joint), got {n_runs}"
        )
    a_j = per_joint_rate(alpha, arm.n_joints)
    t0 = time.perf_counter()
    free = fault_free_runs(n_runs, seed=seed, arm=arm, dt=float(params.dt), mismatch=mismatch, encoder_noise=encoder_noise, plant=plant)
    cast, free, n_steps, _ = prepare_batch(arm, params, free, n_steps, dtype)
    peaks = window_peaks(cast, free, n_steps, progress=progress).astype(np.float64)
    h = np.quantile(peaks, 1.0 - a_j, axis=0, method="higher")
    over = peaks > h
    gumbel = np.asarray(tail_threshold(peaks, tail_factor(alpha, arm.n_joints)))
    return dict(
        threshold=h,
        exceed=over.sum(0),
        false_alarm_rate_calibration=float(over.any(-1).mean()),
        n_runs=n_runs,
        false_alarm_rate=alpha,
        pool_gumbel_threshold=gumbel,
        seconds=time.perf_counter() - t0,
    )
