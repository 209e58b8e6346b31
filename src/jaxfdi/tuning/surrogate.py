"""The smooth surrogate of the hard FDI rule: sigmoid alarms over a checkpointed scan per
scenario, Gumbel thresholds for a false-alarm rate, and the objective.

The objective's thresholds come from its fault-free runs and are applied to its faulty runs;
the detection statistic does not depend on them, so both batches run in one scan that keeps
each sample's window minimum (``surrogate_series``), and the sigmoid alarms are summed after
it (``series_terms``): one copy of the step to trace and compile instead of two (half the
compile time of the gradient program, docs/performance.md). The calibration, which needs only
the fault-free peaks of many runs, streams them (``surrogate_rollout``).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi._validation import check_positive, check_range
from jaxfdi.core.detection import excitation
from jaxfdi.fusion import PLAIN, SIMULATOR
from jaxfdi.sim.loop import Features, init_state, rollout_consts, step
from jaxfdi.sim.params import SimParams
from jaxfdi.sim.records import Scenario
from jaxfdi.tuning.params import from_log
from jaxfdi.tuning.stability import default_radius, stability_margins

# the gradient program: noisy scenarios, no kernel boundaries (they only add compile time there)
GRADIENT = Features(layout=PLAIN)
# forward-only passes (calibration peaks, objective values without gradients): the simulator's
# layout, several times faster when nothing is differentiated
FORWARD = Features(layout=SIMULATOR)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SurrogateSettings:
    """Weights of the objective (numbers: changing them never recompiles).

    Attributes:
      temperature: () ``T`` of the sigmoids in V.
      tail_z: () ``z`` of ``tail_threshold``: the per-joint Gumbel quantile factor of the
        false-alarm rate per run (``tail_factor``).
      stability_weight: () weight of the stability penalty (ms).
      stability_delta: () width of the penalty band on ``1 - k_i^2``.
      radius: (J,) pole-radius bound ``r_j`` of the observer loop.
      threshold_scale: (J,) factor on the Gumbel thresholds: the empirical quantile over the
        Gumbel one, measured on a large fault-free pool by ``tune``'s re-calibrations (1:
        the Gumbel law as it is).
    """

    temperature: jax.Array
    tail_z: jax.Array
    stability_weight: jax.Array
    stability_delta: jax.Array
    radius: jax.Array
    threshold_scale: jax.Array


def per_joint_rate(false_alarm_rate: float, n_joints: int) -> float:
    """``alpha_j = 1 - (1 - alpha)^(1/J)``: the per-joint rate whose union over ``J``
    independent joints is ``alpha`` per run."""
    return float(-np.expm1(np.log1p(-false_alarm_rate) / n_joints))


def tail_factor(false_alarm_rate: float, n_joints: int) -> float:
    """``z`` such that ``mean + z std`` is the ``1 - alpha_j`` quantile of a Gumbel law
    (method of moments: scale ``std sqrt(6) / pi``, location ``mean - euler_gamma scale``)."""
    a = per_joint_rate(false_alarm_rate, n_joints)
    return float(np.sqrt(6.0) / np.pi * (-np.log(-np.log1p(-a)) - np.euler_gamma))


def tail_threshold(peaks: jax.Array, z) -> jax.Array:
    """Gumbel moment estimate of the threshold from per-run peaks ``(R, J)`` (V), ``R >= 2``
    fault-free runs: ``mean + z std`` over runs, (J,). Differentiable in the peaks."""
    return jnp.mean(peaks, 0) + z * jnp.std(peaks, 0, ddof=1)


def tail_runs(peaks: np.ndarray, k: int = 2) -> np.ndarray:
    """Indices (k J,) of each joint's ``k`` largest healthy peaks in ``peaks`` (R, J), joint by
    joint (a run may appear twice): the runs that carry the ``"max"`` rule's value and gradient,
    in a fixed count so the program that takes them compiles once."""
    return np.argsort(-np.asarray(peaks), axis=0, kind="stable")[:k].T.ravel()


def min_calibration_runs(false_alarm_rate: float, n_joints: int) -> int:
    """Fewest fault-free runs whose ``1 - alpha_j`` quantile has one run above it per joint."""
    return int(np.ceil(1.0 / per_joint_rate(false_alarm_rate, n_joints)))


def check_false_alarm_rate(false_alarm_rate: float) -> float:
    """The target false-alarm rate per fault-free run must lie in (0, 0.5)."""
    check_range("false_alarm_rate", false_alarm_rate, 0.0, 0.5, lo_open=True, hi_open=True)
    return float(false_alarm_rate)


def make_settings(
    params: SimParams, *, temperature=0.02, false_alarm_rate=2.5e-4, stability_weight=1e3, stability_delta=2e-4, rho_max=0.999, speed_ratio=1.0
) -> SurrogateSettings:
    """``SurrogateSettings`` with checked values, the Gumbel factor of ``false_alarm_rate``
    (per fault-free run, all joints together) and the radius bound of ``default_radius`` (1
    where the generator is not the observer's loop, which is then not tuned: any nominal model)."""
    n_joints = int(np.shape(params.observer.k_r)[-1])
    radius = default_radius(params, rho_max, speed_ratio) if params.generator.observer_loop else np.ones(n_joints)
    return SurrogateSettings(
        temperature=np.float64(check_positive("temperature", temperature)),
        tail_z=np.float64(tail_factor(check_false_alarm_rate(false_alarm_rate), n_joints)),
        stability_weight=np.float64(check_positive("stability_weight", stability_weight)),
        stability_delta=np.float64(check_positive("stability_delta", stability_delta)),
        radius=radius,
        threshold_scale=np.ones(n_joints),
    )


def stability_penalty(params: SimParams, settings: SurrogateSettings) -> jax.Array:
    """``sum relu(delta - margin)^2 / delta^2`` over joints and Schur-Cohn margins: () (0 when
    the residual generator is not the observer: its loop is then not tuned)."""
    if not params.generator.observer_loop:
        return jnp.zeros((), jnp.asarray(params.dt).dtype)
    margin = stability_margins(params.observer, params.dt, settings.radius)
    delta = settings.stability_delta
    return jnp.sum(jnp.square(jax.nn.relu(delta - margin) / delta))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SurrogateTerms:
    """Per-scenario accumulators (leading axis B when batched).

    Attributes:
      run_delay: () expected isolation delay of the run (its last faulty joint's alarm), samples.
      run_mask: () bool, a faulty run with onset in the horizon whose faulty joints were all excited.
      peak: (J,) largest window minimum ``w`` while the joint was healthy, V.
    """

    run_delay: jax.Array
    run_mask: jax.Array
    peak: jax.Array


def window_minimum(window, s, hold: int):
    """The window minimum ``w (J,)`` of the statistic ``s (J,)`` and the previous ``hold - 1``
    samples ``window (hold - 1, J)`` (zeros before the first ones), and the next window."""
    if hold <= 1:
        return s, window
    return jnp.minimum(s, jnp.min(window, 0)), jnp.concatenate([window[1:], s[None]], 0)


def checkpointed_scan(one, carry, n_steps: int, block: int):
    """``lax.scan(one, carry, None, length=n_steps)`` in checkpointed blocks of ``block``
    samples (the reverse pass keeps one carry per block and recomputes the block): the final
    carry and the stacked outputs (or None where ``one`` outputs None)."""

    def run(c, length):
        return jax.lax.scan(one, c, None, length=length)

    block = min(block, n_steps)
    n_blocks, rest = divmod(n_steps, block)
    inner = jax.checkpoint(functools.partial(run, length=block), prevent_cse=False)
    carry, ys = jax.lax.scan(lambda c, _: inner(c), carry, None, length=n_blocks)
    ys = jax.tree_util.tree_map(lambda y: y.reshape((n_blocks * block,) + y.shape[2:]), ys)
    if rest:
        carry, tail = jax.checkpoint(functools.partial(run, length=rest), prevent_cse=False)(carry)
        ys = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b], 0), ys, tail)
    return carry, ys


def surrogate_rollout(params: SimParams, scenario: Scenario, temperature, n_steps: int, hold: int, block: int, features: Features = GRADIENT) -> SurrogateTerms:
    """One (unbatched) scenario through ``jaxfdi.sim.loop.step``, accumulating the surrogate.

    Args:
      params: parameters (the traced gains and thresholds inside).
      scenario: one scenario (no batch axis).
      temperature: () sigmoid temperature ``T`` in V.
      n_steps: horizon (static); hold: ``m`` (static); block: checkpoint block length (static).
      features: the step's static switches (``GRADIENT``; forward-only callers such as the
        calibration pass the simulator's layout, which runs faster without gradients).
    """
    consts = rollout_consts(params, scenario)
    state = init_state(params, scenario, consts[0], n_steps, features)
    n_joints = scenario.theta_start.shape[-1]
    dtype = scenario.theta_start.dtype
    h = params.detector.threshold
    zeros = jnp.zeros(n_joints, dtype)
    acc = dict(window=jnp.zeros((max(hold - 1, 0), n_joints), dtype), log_surv=zeros, run_delay=jnp.zeros((), dtype), peak=zeros)

    def one(carry, _):
        state, acc, n = carry
        state, sig = step(params, scenario, consts, state, n, n_steps, features)
        w, window = window_minimum(acc["window"], sig["stat"], hold)
        z = (w - h) / temperature
        active = n.astype(dtype) * params.dt >= consts[3]  # each joint's fault start
        faulty = active & (scenario.fault > 0)
        log_surv = acc["log_surv"] + jnp.where(faulty, -jax.nn.softplus(z), 0.0)
        # P(every faulty joint has alarmed) = prod (1 - S_j); -expm1 keeps 1 - S exact near S = 1
        all_alarmed = jnp.prod(jnp.where(faulty, -jnp.expm1(log_surv), 1.0))
        acc = dict(
            window=window,
            log_surv=log_surv,
            run_delay=acc["run_delay"] + jnp.where(jnp.any(faulty), 1.0 - all_alarmed, 0.0),
            peak=jnp.maximum(acc["peak"], jnp.where(faulty, 0.0, w)),
        )
        return (state, acc, n + 1), None

    (final, acc, _), _ = checkpointed_scan(one, (state, acc, jnp.asarray(0, jnp.int32)), n_steps, block)
    faulty = scenario.fault > 0
    run_mask = jnp.any(faulty & (final.onset_step < n_steps)) & jnp.all(excitation(params.detector, final.signature) | ~faulty)
    return SurrogateTerms(run_delay=jnp.where(run_mask, acc["run_delay"], 0.0), run_mask=run_mask, peak=acc["peak"])


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SurrogateSeries:
    """What the surrogate needs of one run before the thresholds are known (leading axis B
    when batched): ``w`` (N, J) the window minimum of the statistic per sample, V; ``start``
    (J,) each joint's fault start, s; ``onset_step`` () the run's first faulty sample
    (``N``: none); ``signature`` (J,) the fault signature peak, V (``Metrics.signature_peak``)."""

    w: jax.Array
    start: jax.Array
    onset_step: jax.Array
    signature: jax.Array


def surrogate_series(params: SimParams, scenario: Scenario, n_steps: int, hold: int, block: int, features: Features = GRADIENT) -> SurrogateSeries:
    """One (unbatched) scenario through ``jaxfdi.sim.loop.step``, keeping the window minimum of
    every sample (``surrogate_rollout``'s accumulators are then ``series_terms`` of it, for
    thresholds found after the run). The statistic does not depend on the thresholds, so runs
    whose thresholds come from other runs of the same batch are simulated together."""
    consts = rollout_consts(params, scenario)
    state = init_state(params, scenario, consts[0], n_steps, features)
    n_joints = scenario.theta_start.shape[-1]
    window = jnp.zeros((max(hold - 1, 0), n_joints), scenario.theta_start.dtype)

    def one(carry, _):
        state, window, n = carry
        state, sig = step(params, scenario, consts, state, n, n_steps, features)
        w, window = window_minimum(window, sig["stat"], hold)
        return (state, window, n + 1), w

    (final, _, _), w = checkpointed_scan(one, (state, window, jnp.asarray(0, jnp.int32)), n_steps, block)
    return SurrogateSeries(w=w, start=consts[3], onset_step=final.onset_step, signature=final.signature)


def faulty_samples(params: SimParams, fault, series: SurrogateSeries) -> jax.Array:
    """(B, N, J) bool: joint ``j`` of run ``b`` is faulty at sample ``n`` (its fault has
    started); ``fault`` (B, J) the runs' fault matrices."""
    n = jnp.arange(series.w.shape[1], dtype=jnp.int32).astype(series.w.dtype)[None, :, None]
    return (n * params.dt >= series.start[:, None, :]) & (fault > 0)[:, None, :]


def healthy_peaks(series: SurrogateSeries, faulty) -> jax.Array:
    """(B, J) the largest window minimum while each joint was healthy (at least 0), V."""
    return jnp.maximum(jnp.max(jnp.where(faulty, 0.0, series.w), 1), 0.0)


def series_terms(params: SimParams, fault, series: SurrogateSeries, threshold, temperature, n_steps: int) -> SurrogateTerms:
    """``surrogate_rollout``'s terms of a (B, ...) batch from its ``series`` (``surrogate_series``)
    at thresholds ``threshold (J,)`` V: the same sums, over the samples at once. ``fault`` (B, J)
    the runs' fault matrices."""
    faulty_joint = fault > 0  # (B, J)
    faulty = faulty_samples(params, fault, series)  # (B, N, J)
    h = jnp.asarray(threshold)[None, :]  # (1, J)
    z = (series.w - h[:, None, :]) / temperature
    log_surv = jnp.cumsum(jnp.where(faulty, -jax.nn.softplus(z), 0.0), axis=1)
    # P(every faulty joint has alarmed) = prod (1 - S_j); -expm1 keeps 1 - S exact near S = 1
    all_alarmed = jnp.prod(jnp.where(faulty, -jnp.expm1(log_surv), 1.0), -1)
    run_delay = jnp.sum(jnp.where(jnp.any(faulty, -1), 1.0 - all_alarmed, 0.0), -1)
    excited = excitation(dataclasses.replace(params.detector, threshold=h), series.signature)
    run_mask = jnp.any(faulty_joint, -1) & (series.onset_step < n_steps) & jnp.all(excited | ~faulty_joint, -1)
    return SurrogateTerms(run_delay=jnp.where(run_mask, run_delay, 0.0), run_mask=run_mask, peak=healthy_peaks(series, faulty))


def batched_series(params: SimParams, scenarios: Scenario, n_steps: int, hold: int, block: int, features: Features = GRADIENT) -> SurrogateSeries:
    """``surrogate_series`` over a (B, ...) batch of scenarios."""
    return jax.vmap(lambda sc: surrogate_series(params, sc, n_steps, hold, block, features))(scenarios)


def joinable(a: Scenario, b: Scenario) -> bool:
    """Whether two scenario batches have the same fields, each batched, of the same row shapes."""
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    return ta == tb and all(np.ndim(x) >= 1 and np.ndim(y) >= 1 and np.shape(x)[1:] == np.shape(y)[1:] and x.dtype == y.dtype for x, y in zip(la, lb))


# how the objective sets each joint's threshold from the fault-free runs' healthy peaks (R, J)
THRESHOLD_RULES = ("gumbel", "max")


def check_rule(rule: str) -> str:
    """``rule`` must be one of ``THRESHOLD_RULES``."""
    if rule not in THRESHOLD_RULES:
        raise ValueError(f"threshold rule must be one of {', '.join(THRESHOLD_RULES)}, got {rule!r}")
    return rule


def objective_terms(
    params: SimParams,
    faulty: Scenario,
    fault_free: Scenario,
    settings: SurrogateSettings,
    n_steps: int,
    hold: int,
    block: int = 64,
    rule: str = "gumbel",
    features: Features = GRADIENT,
) -> dict:
    """The surrogate over a (B, ...) batch of faulty runs and an (R, ...) batch of fault-free
    runs (``R >= 2``): dict of terms. Traceable (jit it).

    ``rule`` (static) sets the thresholds from the fault-free peaks: ``"gumbel"`` the Gumbel
    moment estimate at the false-alarm rate of ``settings`` (``tail_threshold``; smooth in every
    run), ``"max"`` each joint's largest peak, the calibration's own rule at ``R`` runs (its
    gradient flows through the argmax runs alone, so a caller may pass just the runs
    ``tail_runs`` picks from a large pool and get the pool's value and gradient). ``features``
    (static): the step's switches (``GRADIENT``; a forward-only caller may pass the simulator's).

    ``threshold`` (J,) the thresholds ``h(K_R, K_I)`` from the fault-free peaks (V);
    ``delay_ms`` () mean expected isolation delay of the runs (``SurrogateTerms.run_mask``)
    at those thresholds (ms); ``stability`` () the loop penalty; ``objective`` () their weighted sum;
    ``peak_max`` () largest healthy window minimum over both batches (V) and
    ``fa_faulty`` () the fraction of faulty runs with a healthy joint or a pre-onset sample
    over ``h`` (hard count, a diagnostic: no gradient).
    """
    check_rule(rule)
    n_free = fault_free.theta_start.shape[0]
    if joinable(fault_free, faulty):  # one scan over both batches: one copy of the step to trace and compile
        both = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b], 0), fault_free, faulty)
        series = batched_series(params, both, n_steps, hold, block, features)
        free_s, faulty_s = (jax.tree_util.tree_map(lambda x, sl=sl: x[sl], series) for sl in (slice(None, n_free), slice(n_free, None)))
    else:
        free_s, faulty_s = (batched_series(params, sc, n_steps, hold, block, features) for sc in (fault_free, faulty))
    free_peak = healthy_peaks(free_s, faulty_samples(params, fault_free.fault, free_s))  # the thresholds need only these
    base = tail_threshold(free_peak, settings.tail_z) if rule == "gumbel" else jnp.max(free_peak, 0)
    h = base * settings.threshold_scale
    terms = series_terms(params, faulty.fault, faulty_s, h, settings.temperature, n_steps)
    count = jnp.maximum(jnp.sum(terms.run_mask), 1)
    delay_ms = jnp.sum(terms.run_delay) / count * params.dt * 1e3
    stab = stability_penalty(params, settings)
    total = delay_ms + settings.stability_weight * stab
    fa_faulty = jnp.mean(jnp.any(terms.peak > jax.lax.stop_gradient(h)[None, :], -1).astype(delay_ms.dtype))
    peak_max = jnp.maximum(jnp.max(terms.peak), jnp.max(free_peak))
    return dict(objective=total, delay_ms=delay_ms, stability=stab, threshold=h, peak_max=peak_max, fa_faulty=fa_faulty)


def objective(
    log_params: dict,
    base: SimParams,
    faulty: Scenario,
    fault_free: Scenario,
    settings: SurrogateSettings,
    n_steps: int,
    hold: int,
    block: int = 64,
    rule: str = "gumbel",
    features: Features = GRADIENT,
):
    """``(objective (), terms dict)`` as a function of the log gains (see ``to_log``);
    ``jax.value_and_grad(objective, has_aux=True)`` differentiates it (``objective_terms``)."""
    terms = objective_terms(from_log(base, log_params), faulty, fault_free, settings, n_steps, hold, block, rule, features)
    return terms["objective"], terms
