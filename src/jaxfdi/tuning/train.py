"""The gradient tuner: configuration, minibatches, the Adam loop, the choice of the final
iterate and the closing threshold calibration."""

from __future__ import annotations

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxfdi._validation import check_nonnegative_int, check_positive, check_positive_int, check_range, check_seed
from jaxfdi.batching import Progress
from jaxfdi.compilecache import SavedProgram
from jaxfdi.core.arm import Arm
from jaxfdi.core.faults import all_fault_matrices
from jaxfdi.core.observer import spectral_radius
from jaxfdi.plants import PLANTS, plant_kind
from jaxfdi.seeds import stream_seed
from jaxfdi.sim.devices import scenario_mesh, shard_scenarios, use_all_cores
from jaxfdi.sim.params import SimParams, default_params
from jaxfdi.sim.run import MAX_STEPS, cast_floats, prepare_batch
from jaxfdi.sim.scenarios import sample_scenarios
from jaxfdi.tuning.calibrate import calibrate_thresholds, fault_free_runs
from jaxfdi.tuning.checkpoint import Checkpoints, TrainState, TuneStopped, checkpoint_lock, open_checkpoint, restore_optimiser, run_identity, stoppable
from jaxfdi.tuning.params import all_trainable, check_trainable, current_values, natural, residual_scale, to_log, with_tuned
from jaxfdi.tuning.stability import loop_radii
from jaxfdi.tuning.surrogate import SurrogateSettings, check_false_alarm_rate, make_settings, min_calibration_runs, objective


@dataclasses.dataclass(frozen=True)
class TuneResult:
    """Outcome of ``tune``: ``params`` (the final gains with the calibrated thresholds,
    concrete float64); ``history`` a list of per-iteration dicts (iteration, seconds,
    temperature, learning_rate, objective, delay_ms, stability, peak_max, fa_faulty, the tuned
    numbers of the generator (k_r, k_i, effort_gain for the observer), threshold: the scaled
    Gumbel thresholds of that iterate, threshold_scale, scenario_steps: simulated so far);
    ``spectral_radius`` the observer loop's (nan when another generator was tuned);
    ``seconds`` the whole run, calibration included; ``calibration`` the dict of
    ``calibrate_thresholds`` (None when skipped); ``scenario_steps`` every simulated
    scenario-step of the run, re-calibrations and the final calibration included (a gradient
    step counts its minibatch once)."""

    params: SimParams
    history: list
    seconds: float
    spectral_radius: np.ndarray
    calibration: dict | None = None
    scenario_steps: int = 0


def check_start(params: SimParams, settings: SurrogateSettings) -> None:
    """Raises ``ValueError`` for a start point the tuner cannot use (unstable observer loop,
    non-positive gains)."""
    for name, v, unit in (("k_r", params.observer.k_r, "V/rad"), ("k_i", params.observer.k_i, "V/(rad s)")):
        check_range(f"start {name}", np.asarray(v, np.float64), 0.0, None, lo_open=True, unit=unit)
    rho = np.asarray(spectral_radius(cast_floats(params.observer, jnp.float64) if jax.config.jax_enable_x64 else params.observer, params.dt))
    if np.any(rho >= 1.0):
        j = int(np.argmax(rho))
        raise ValueError(f"the starting observer loop is unstable: spectral radius {rho[j]:.6g} >= 1 on joint {j + 1} (lower K_R/K_I)")


def objective_and_grad(base, faulty, fault_free, settings, n_steps, hold, block, log_params):
    return jax.value_and_grad(objective, has_aux=True)(log_params, base, faulty, fault_free, settings, n_steps, hold, block)


@functools.cache
def gradient_program(n_steps: int, hold: int, block: int) -> SavedProgram:
    """``objective_and_grad`` jitted for a horizon, hold and checkpoint block, arguments
    ``(base, faulty, fault_free, settings, log_params)``, saved between processes
    (``jaxfdi.compilecache``): a warm ``jaxfdi tune`` does not trace the gradient again."""
    fn = lambda base, faulty, free, settings, lp: objective_and_grad(base, faulty, free, settings, n_steps, hold, block, lp)  # noqa: E731
    return SavedProgram(fn, f"tuning.objective_and_grad{(n_steps, hold, block)}")


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """Every option of ``tune``, checked when built (``ValueError`` naming the field).

    Attributes:
      iterations: maximum number of optimiser steps.
      budget: wall-clock limit of the optimisation in s (None: none), checked after each
        step (the first includes compilation); the calibration comes on top.
      batch_size: scenarios per fresh minibatch: a ``fault_free_fraction`` of them (at least
        2) fault-free, for the thresholds, the rest cycling through the ``2**J - 1`` non-zero
        fault matrices, for the delay.
      n_steps: horizon in samples.
      seed: the user seed; minibatches, re-calibrations and the final calibration draw from
        its named streams (``jaxfdi.seeds``), never from each other's runs.
      learning_rate: Adam step in log space at the start (0.05: about 5 % per step), decayed
        by an optax cosine schedule to a tenth over the run's progress ``max(i /
        (iterations - 1), elapsed / budget)``, so the last iterate settles.
      temperature_start, temperature_end: sigmoid temperature in V, geometric (optax
        exponential) schedule over the same progress, so a budget-limited run still ends cold.
      false_alarm_rate: target false alarms per noisy fault-free run (all joints together).
      calibration_runs: fault-free runs of the final calibration (0: keep the Gumbel
        thresholds of the last iterate).
      stability_weight, rho_max, speed_ratio: see ``make_settings``.
      block: checkpoint block length in samples.
      mismatch, encoder_noise: scenario randomisation (as ``sample_scenarios``), rad.
      plant: the real joints of the runs, ``"servo"`` (decoupled DC servos) or ``"rigid"`` (the
        coupled arm, ``jaxfdi.dynamics``); the observer's model stays ``base``'s (it must be
        the servo model: the stability penalty is that of its linear loop).
      fault_free_fraction: share of each minibatch that is fault-free, in (0, 1).
      trainable: the parameters optimised (None: those of the residual generator,
        ``trainable_of``), a subset of that generator's.
      recalibrate_every, recalibrate_runs: every ``recalibrate_every`` iterations (0: never)
        the current thresholds are calibrated on ``recalibrate_runs`` fresh fault-free runs,
        and the ratio of that quantile to the Gumbel estimate on the same runs scales the
        minibatch thresholds (``SurrogateSettings.threshold_scale``): a few hundred
        fault-free runs cannot see a per-joint tail of 1e-4, and uncorrected the optimiser
        drifts to where the estimate is most optimistic.
    """

    iterations: int = 100
    budget: float | None = None
    batch_size: int = 512
    n_steps: int = 3000
    seed: int = 0
    learning_rate: float = 0.05
    temperature_start: float = 0.1
    temperature_end: float = 0.01
    false_alarm_rate: float = 2.5e-4
    calibration_runs: int = 65536
    stability_weight: float = 1e3
    rho_max: float = 0.999
    speed_ratio: float = 1.0
    block: int = 64
    mismatch: float = 0.05
    encoder_noise: float = 2e-4
    fault_free_fraction: float = 0.25
    trainable: tuple | None = None
    recalibrate_every: int = 40
    recalibrate_runs: int = 24000
    plant: str = "servo"

    def __post_init__(self):
        for k in ("iterations", "batch_size", "n_steps", "block"):
            check_positive_int(k, getattr(self, k))
        for k in ("calibration_runs", "recalibrate_every", "recalibrate_runs"):
            check_nonnegative_int(k, getattr(self, k))
        check_seed("seed", self.seed)
        if self.n_steps > MAX_STEPS:
            raise ValueError(f"n_steps = {self.n_steps} is more than {MAX_STEPS} samples (the step counters are int32)")
        if self.budget is not None:
            check_positive("budget (s)", self.budget)
        for k in ("learning_rate", "temperature_start", "temperature_end", "stability_weight", "rho_max", "speed_ratio"):
            check_positive(k, getattr(self, k))
        check_false_alarm_rate(self.false_alarm_rate)
        check_range("fault_free_fraction", self.fault_free_fraction, 0.0, 1.0, lo_open=True, hi_open=True)
        check_range("mismatch", self.mismatch, 0.0, 0.9)
        check_range("encoder_noise", self.encoder_noise, 0.0, None, unit="rad")
        if self.plant not in PLANTS:
            raise ValueError(f"plant must be one of {', '.join(PLANTS)}, got {self.plant!r}")
        if self.trainable is not None:
            object.__setattr__(self, "trainable", tuple(self.trainable))
            if not self.trainable or not set(self.trainable) <= set(all_trainable()):
                raise ValueError(f"trainable must be a non-empty subset of {all_trainable()}, got {self.trainable}")
        if self.batch_size - self.n_fault_free < 1:
            raise ValueError(
                f"batch_size must be at least {self.n_fault_free + 1} ({self.n_fault_free} fault-free runs for the thresholds and one faulty run), got {self.batch_size}"
            )

    @property
    def n_fault_free(self) -> int:
        return max(2, int(round(self.batch_size * self.fault_free_fraction)))

    def check_for(self, n_joints: int) -> None:
        """The checks that depend on the arm: enough calibration runs for the per-joint tail."""
        need = min_calibration_runs(self.false_alarm_rate, n_joints)
        if 0 < self.calibration_runs < need:
            raise ValueError(f"calibration_runs must be 0 or at least {need} for false_alarm_rate {self.false_alarm_rate:g}, got {self.calibration_runs}")
        if self.recalibrate_every and self.recalibrate_runs < need:
            raise ValueError(f"recalibrate_runs must be at least {need} for false_alarm_rate {self.false_alarm_rate:g}, got {self.recalibrate_runs}")


def minibatch_sampler(config: TuneConfig, base: SimParams, arm: Arm, dtype):
    """``i -> (faulty, fault_free)``: minibatch ``i`` as float ``dtype`` scenario batches,
    sharded over the local devices when they divide it."""
    n_free = config.n_fault_free
    kw = dict(arm=arm, dt=float(base.dt), mismatch=config.mismatch, encoder_noise=config.encoder_noise, plant=config.plant)
    faults = all_fault_matrices(arm.n_joints)[1:]
    devices = jax.local_devices()
    split_ok = len(devices) > 1 and config.batch_size % len(devices) == 0 and n_free % len(devices) == 0
    mesh = scenario_mesh(devices) if split_ok else None

    def prepare(sc):
        _, sc, _, _ = prepare_batch(arm, base, sc, config.n_steps, dtype)
        return shard_scenarios(sc, mesh) if mesh is not None else sc

    def sample(i):
        faulty = sample_scenarios(config.batch_size - n_free, seed=stream_seed(config.seed, "tune_faulty", i), faults=faults, **kw)
        free = fault_free_runs(n_free, seed=stream_seed(config.seed, "tune_fault_free", i), **kw)
        return prepare(faulty), prepare(free)

    return sample


def schedules(config: TuneConfig):
    """``progress in [0, 1] -> (learning-rate factor, temperature V)``: optax schedules
    evaluated on the run's progress (steps or wall clock, whichever is further)."""
    resolution = 10_000  # schedule steps per run: progress is continuous
    lr = optax.cosine_decay_schedule(1.0, resolution, alpha=0.1)
    temp = optax.exponential_decay(config.temperature_start, resolution, config.temperature_end / config.temperature_start)
    return lambda frac: (float(lr(round(frac * resolution))), float(temp(round(frac * resolution))))


def recalibrated(
    settings: SurrogateSettings, config: TuneConfig, params: SimParams, i: int, arm: Arm, dtype, progress: Progress | None = None
) -> SurrogateSettings:
    """``settings`` with ``threshold_scale`` = empirical / Gumbel thresholds of ``params``."""
    cal = calibrate_thresholds(
        params,
        false_alarm_rate=config.false_alarm_rate,
        n_runs=config.recalibrate_runs,
        n_steps=config.n_steps,
        seed=stream_seed(config.seed, "tune_recalibration", i),
        arm=arm,
        mismatch=config.mismatch,
        encoder_noise=config.encoder_noise,
        dtype=dtype,
        plant=config.plant,
        progress=progress,
    )
    return dataclasses.replace(settings, threshold_scale=np.asarray(cal["threshold"] / cal["pool_gumbel_threshold"], np.float64))


def optimiser(config: TuneConfig):
    """``(optax transformation, jitted step (grads, state, log_params, lr_scale) -> (log_params, state))``."""
    opt = optax.apply_if_finite(optax.chain(optax.clip_by_global_norm(1.0), optax.adam(config.learning_rate)), max_consecutive_errors=5)

    @jax.jit  # one dispatch instead of dozens of small eager optax ops per step
    def opt_step(grads, opt_state, log_params, lr_scale):
        updates, opt_state = opt.update(grads, opt_state, log_params)
        updates = jax.tree_util.tree_map(lambda u: u * lr_scale, updates)
        return optax.apply_updates(log_params, updates), opt_state

    return opt, opt_step


def iteration_record(i, seconds, temp, lr, terms, current, settings, sim_steps) -> dict:
    """One history entry (see ``TuneResult``)."""
    terms = jax.device_get(terms)
    return dict(
        iteration=i,
        seconds=seconds,
        temperature=temp,
        learning_rate=lr,
        **{k: float(v) for k, v in terms.items() if k != "threshold"},
        **{k: v.tolist() for k, v in current.items()},
        threshold=np.asarray(terms["threshold"], np.float64).tolist(),
        threshold_scale=np.asarray(settings.threshold_scale).tolist(),
        scenario_steps=sim_steps,
    )


def report(progress: Progress | None, rec: dict, total: int) -> None:
    if progress is not None:
        info = dict(obj=f"{rec['objective']:.4g}", delay=f"{rec['delay_ms']:.1f}ms", h=f"{max(rec['threshold']):.3g}V", T=f"{rec['temperature']:.3g}")
        progress(rec["iteration"] + 1, total, info)


def train(
    base: SimParams,
    config: TuneConfig,
    settings: SurrogateSettings,
    arm: Arm,
    dtype,
    progress: Progress | None = None,
    *,
    resume_from: TrainState | None = None,
    checkpoints: Checkpoints | None = None,
    stop=None,
) -> tuple[list, dict]:
    """The Adam loop on the log gains. Returns ``(history, final natural values)`` and the
    settings' last threshold scale inside each history record.

    ``resume_from`` continues a saved state (the same iterates as a run never stopped, bitwise
    on the same machine and program); ``checkpoints`` saves it; ``stop()`` (True: stop) is
    asked before each iteration and during re-calibrations: the loop then saves its state
    and raises ``TuneStopped``."""
    sample = minibatch_sampler(config, base, arm, dtype)
    schedule = schedules(config)
    hold = int(np.asarray(base.detector.hold))
    grad_fn = gradient_program(config.n_steps, hold, config.block)
    opt, opt_step = optimiser(config)
    base_c = cast_floats(base, dtype)
    trainable = check_trainable(base, config.trainable)
    log_params = {k: jnp.asarray(v, dtype) for k, v in to_log(base).items() if k in trainable}
    fixed = current_values(base)
    values = lambda lp: {k: np.asarray(v, np.float64) for k, v in (fixed | natural(base, jax.device_get(lp))).items()}  # noqa: E731
    scale = residual_scale(base)  # the temperatures are in V of x_c1
    opt_state = opt.init(log_params)
    r = resume_from or TrainState(0, {}, [], settings.threshold_scale, 0, 0.0, [])
    if resume_from is not None:
        log_params, opt_state = restore_optimiser(resume_from, log_params, opt_state)
        settings = dataclasses.replace(settings, threshold_scale=np.asarray(r.threshold_scale, np.float64))
    history, sim_steps, start, i = list(r.history), r.scenario_steps, time.perf_counter() - r.seconds, r.next_iteration

    def snapshot(finished=False) -> TrainState:
        leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(jax.device_get(opt_state))]
        lp = {k: np.asarray(v) for k, v in jax.device_get(log_params).items()}
        return TrainState(i, lp, leaves, np.asarray(settings.threshold_scale, np.float64), sim_steps, time.perf_counter() - start, list(history), finished)

    def check_stop(*_):  # between iterations and the re-calibration's chunks: the state is that before iteration i
        if stop is not None and stop():
            if checkpoints is not None:
                checkpoints.save(snapshot())
            raise TuneStopped(i, checkpoints.path if checkpoints is not None else None)

    while not r.finished and i < config.iterations:
        check_stop()
        frac = i / max(config.iterations - 1, 1)
        if config.budget is not None:
            frac = min(1.0, max(frac, (time.perf_counter() - start) / config.budget))
        lr_scale, temp = schedule(frac)
        current = values(log_params)
        if config.recalibrate_every and i % config.recalibrate_every == 0:
            settings = recalibrated(settings, config, with_tuned(base, current, base.detector.threshold), i, arm, dtype, check_stop)
            sim_steps += config.recalibrate_runs * config.n_steps
        faulty, free = sample(i)
        sim_steps += config.batch_size * config.n_steps
        sett = cast_floats(dataclasses.replace(settings, temperature=np.float64(temp * scale)), dtype)
        (_, terms), grads = grad_fn(base_c, faulty, free, sett, log_params)
        log_params, opt_state = opt_step(grads, opt_state, log_params, jnp.asarray(lr_scale, dtype))
        history.append(iteration_record(i, time.perf_counter() - start, temp, config.learning_rate * lr_scale, terms, current, settings, sim_steps))
        report(progress, history[-1], config.iterations)
        i += 1
        if config.budget is not None and history[-1]["seconds"] >= config.budget:
            break
        if checkpoints is not None and i % checkpoints.every == 0:
            checkpoints.save(snapshot())
    if checkpoints is not None and not r.finished:
        checkpoints.save(snapshot(finished=True))
    # the last iterate's Gumbel thresholds were never computed: it takes the previous step's,
    # which the calibration replaces anyway
    return history, values(log_params) | {"threshold": np.asarray(history[-1]["threshold"])}


def pick_final(base: SimParams, history: list, last: dict, radius) -> dict:
    """The last iterate, unless it breaks the observer's loop bound (the penalty is soft):
    then the latest iterate that keeps it (at worst the start, when the start is inside it).
    Another generator's iterates are always inside their ranges (``tuning.params``)."""
    if not base.generator.observer_loop:
        return last
    feasible = lambda r: bool(np.all(loop_radii(base, r["k_r"], r["k_i"]) < np.asarray(radius)))  # noqa: E731
    if feasible(last):
        return last
    return next(({k: np.asarray(r[k]) for k in last} for r in reversed(history) if feasible(r)), last)


def tune(
    base: SimParams | None = None,
    config: TuneConfig | None = None,
    *,
    arm: Arm | None = None,
    dtype=jnp.float32,
    progress: Progress | None = None,
    calibration_progress: Progress | None = None,
    checkpoint=None,
    checkpoint_every: int = 10,
    resume: bool = False,
    stop=None,
    **options,
) -> TuneResult:
    """Adam on the log gains, one fresh minibatch of scenarios per iteration, then the
    empirical threshold calibration.

    Args:
      base: the starting parameters (default ``default_params()``); its other fields stay
        (its thresholds are not used: they follow from the gains).
      config: a ``TuneConfig``; ``options`` override its fields (``tune(iterations=50)``),
        ``temperature=(start, end)`` sets both temperatures.
      arm: the arm (default ``Arm()``); dtype: float32 (default, fast) or float64.
      progress: ``progress(done, total, info)`` after every iteration;
        calibration_progress: the same for the chunks of the final calibration.
      checkpoint: a file (``.npz``) that holds the loop's whole state (``tuning.checkpoint``),
        written atomically every ``checkpoint_every`` iterations, on a stop and when the loop
        ends; a file already there is refused unless ``resume``, and so is a second run on the
        same file while one holds its lock (``.NAME.lock`` beside it). None: no checkpoint.
      resume: continue from ``checkpoint`` (when it exists; else start afresh). A checkpoint
        of another run (config, start, arm or dtype differ) is refused with a ``ValueError``
        that names the differences. The resumed run ends with the parameters of a run never
        stopped, bitwise on the same machine and program (not with a ``budget``: its
        progress is wall-clock time).
      stop: ``stop() -> bool`` asked before each iteration and after each chunk of a
        calibration; once True the run saves its state and raises ``TuneStopped``.
    Returns:
      ``TuneResult``; ``params`` (float64 numpy leaves) holds the last iterate, or, if that
      breaks the loop bound, the latest iterate that keeps it, with calibrated thresholds.
      On CPU it uses every core as ``simulate`` does.
    """
    use_all_cores()
    if "temperature" in options:
        options["temperature_start"], options["temperature_end"] = options.pop("temperature")
    config = dataclasses.replace(config or TuneConfig(), **options)
    base = default_params() if base is None else base
    observer = base.generator.observer_loop
    if observer and plant_kind(base.observer.model) != "servo":
        raise ValueError("tune needs the observer's servo model (default_params(model='servo')): its stability penalty is that of the linear observer loop")
    check_trainable(base, config.trainable)
    if base.diagnosis.outputs is not None:
        raise ValueError(
            f"tune tunes the x_c1 residuals on every encoder: give params with outputs=None, got outputs={list(base.diagnosis.outputs)} (the tuned gains then serve any output set)"
        )
    arm = Arm() if arm is None else arm
    config.check_for(arm.n_joints)
    settings = make_settings(
        base,
        temperature=config.temperature_start,
        false_alarm_rate=config.false_alarm_rate,
        stability_weight=config.stability_weight,
        rho_max=config.rho_max,
        speed_ratio=config.speed_ratio,
    )
    if observer:
        check_start(base, settings)
    with checkpoint_lock(checkpoint):  # one run at a time writes a checkpoint
        checkpoints, state = open_checkpoint(checkpoint, checkpoint_every, resume, run_identity(config, base, arm, dtype))
        start = time.perf_counter()
        history, last = train(base, config, settings, arm, dtype, progress, resume_from=state, checkpoints=checkpoints, stop=stop)
        final = pick_final(base, history, last, settings.radius)
        tuned = {k: v for k, v in final.items() if k != "threshold"}
        params = with_tuned(base, tuned, final["threshold"])
        calibration = None
        if config.calibration_runs:
            calibration = calibrate_thresholds(
                params,
                false_alarm_rate=config.false_alarm_rate,
                n_runs=config.calibration_runs,
                n_steps=config.n_steps,
                seed=stream_seed(config.seed, "tune_calibration"),
                arm=arm,
                mismatch=config.mismatch,
                encoder_noise=config.encoder_noise,
                dtype=dtype,
                progress=stoppable(calibration_progress, stop, len(history), checkpoint),
                plant=config.plant,
            )
            calibration["gumbel_threshold"] = np.asarray(final["threshold"], np.float64)
            params = with_tuned(base, tuned, calibration["threshold"])
    steps = history[-1]["scenario_steps"] + config.calibration_runs * config.n_steps
    return TuneResult(
        params=params,
        history=history,
        seconds=time.perf_counter() - start,
        spectral_radius=np.asarray(spectral_radius(params.observer, params.dt)) if observer else np.full(arm.n_joints, np.nan),
        calibration=calibration,
        scenario_steps=steps,
    )
