"""Gradient tuning of the FDI gains ``K_R``, ``K_I`` (eq. 4) and the thresholds ``h``.

The paper asks that the FDI structure be asymptotically stable and respond faster than the
real plant (section 2); within those limits we want the gains that isolate a blocked joint
fastest under sensor noise and plant mismatch, without false alarms. The hard detector
(``s > h`` for ``m`` consecutive samples) has zero gradient almost everywhere, so the
optimiser works on a smooth surrogate, and the hard detector stays the judge
(``evaluate``).

**Surrogate** (per scenario, streamed inside one ``lax.scan``, no stored trajectory). The
hard rule "``s > h`` on the last ``m`` samples" is exactly "``w_n > h``" for the running
window minimum ``w_n = min(s_{n-m+1}, ..., s_n)`` (``s`` = the simulator's statistic
``|x_c1|``, samples before the start count as 0). Each joint alarms at sample ``n`` with
probability ``p_n = sigmoid((w_n - h) / T)``, independently, so

* *isolation delay* of a faulty joint (own alarm after onset ``n_f``): survival
  ``S_n = prod_{k=n_f}^{n} (1 - p_k)`` (accumulated as ``log S`` with ``-softplus``), and the
  expected delay ``E[D] = Ts sum_{n >= n_f} S_n`` (truncated at the horizon: a miss costs the
  rest of the run). As ``T -> 0`` it is exactly the hard alarm delay. Averaged over the
  faulty joints that are excited (``Metrics.excited``), per joint (isolation = each faulty
  joint's own alarm), in ms;
* *false alarms* on every joint while healthy (fault-free runs, healthy joints, samples
  before onset): the hard false alarm is ``max_healthy w_n > h``; its surrogate is the
  one-event hazard ``softplus((max w_n - h) / T)`` (``= -log(1 - sigmoid)``: ``~ P(false
  alarm)`` when small, linear in the excess when not, so it never saturates), summed over
  joints and averaged over runs. A per-sample hazard would be swamped at high ``T`` by the
  thousands of quiet samples; the peak is what the hard rule sees;
* *stability and speed*: the discrete observer loop (``observer.loop_matrix``) must have all
  poles inside the radius ``r_j = min(rho_max, rho_ctrl_j ** speed_ratio)``, where
  ``rho_ctrl`` is the spectral radius of the real plant's PI loop (the same structure with
  ``kp, ki``, i.e. the plant's own closed-loop response): ``rho <= rho_ctrl`` means the
  slowest observer mode decays at least as fast as the plant's slowest closed-loop mode.
  ``eigvals`` has ill-conditioned gradients at repeated roots, so the constraint is the
  Schur-Cohn (Jury) test of the characteristic polynomial of the loop matrix scaled by
  ``r``: ``p(r w)`` is stable iff every reflection coefficient has ``|k_i| < 1``; the
  penalty is ``sum relu(delta - (1 - k_i^2))^2 / delta^2`` (zero well inside, smooth).

``objective = delay_ms + fa_weight * fa_hazard + stability_weight * stability_penalty``.

**Temperature schedule.** ``T`` (V) falls geometrically from ``temperature[0]`` to
``temperature[1]`` over the iterations. A warm start (``T ~ 0.1 V``, a few ms of the
rising ``x_c1`` after a block) gives smooth, low-variance gradients where the hard
objective is piecewise constant; the cold end (``T ~ 0.01 V``) makes the surrogate close to
the hard detector, and the false-alarm hazard then asks for a margin of a few ``T`` between
the largest healthy window minimum of the minibatch and ``h``.

**Memory.** The scan is nested: an outer scan over blocks of ``block`` samples, each block a
``jax.checkpoint``-ed inner scan, so reverse mode stores one carry per block and recomputes
the inside: memory ~ ``B (N / block + block)`` carries, not ``B N``.

Parameters are optimised as logarithms (gains and thresholds stay positive) with optax
Adam on freshly sampled minibatches of scenarios.
"""

from __future__ import annotations

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from ._validation import check_positive, check_positive_int, check_range
from .arm import Arm
from .observer import ObserverGains, loop_matrix, spectral_radius
from .plant import split
from .sensors import stream_key
from .simulate import SimParams, Scenario, _cast, init_state, step, validate_inputs

TRAINABLE = ("k_r", "k_i", "threshold")


# --- parameters ----------------------------------------------------------------------


def to_log(params: SimParams) -> dict:
    """The tuned numbers of ``params`` as logs: ``{"k_r", "k_i", "threshold"}``, each (J,)."""
    return dict(
        k_r=jnp.log(jnp.asarray(params.observer.k_r)),
        k_i=jnp.log(jnp.asarray(params.observer.k_i)),
        threshold=jnp.log(jnp.asarray(params.detector.threshold)),
    )


def from_log(base: SimParams, log_params: dict) -> SimParams:
    """``base`` with ``K_R``, ``K_I`` (V/rad, V/(rad s)) and ``h`` (V) set to ``exp(log_params)``."""
    obs = dataclasses.replace(base.observer, k_r=jnp.exp(log_params["k_r"]), k_i=jnp.exp(log_params["k_i"]))
    det = dataclasses.replace(base.detector, threshold=jnp.exp(log_params["threshold"]))
    return dataclasses.replace(base, observer=obs, detector=det)


def with_gains(base: SimParams, k_r, k_i, threshold) -> SimParams:
    """``base`` with new concrete gains and thresholds (each broadcast to (J,), float64)."""
    n = np.shape(base.observer.k_r)
    f = lambda v: np.broadcast_to(np.asarray(v, np.float64), n).copy()  # noqa: E731
    return dataclasses.replace(
        base,
        observer=dataclasses.replace(base.observer, k_r=f(k_r), k_i=f(k_i)),
        detector=dataclasses.replace(base.detector, threshold=f(threshold)),
    )


# --- stability -----------------------------------------------------------------------


def char_poly(m: jax.Array) -> jax.Array:
    """Characteristic polynomial ``det(z I - m)`` of ``m (..., d, d)`` by Faddeev-LeVerrier:
    (..., d + 1) coefficients, highest power first (leading 1). Differentiable, no eigvals."""
    d = m.shape[-1]
    eye = jnp.broadcast_to(jnp.eye(d, dtype=m.dtype), m.shape)
    coeffs = [jnp.ones(m.shape[:-2], m.dtype)]
    mk = jnp.zeros_like(m)
    for k in range(1, d + 1):
        mk = m @ (mk + coeffs[-1][..., None, None] * eye)
        coeffs.append(-jnp.trace(mk, axis1=-2, axis2=-1) / k)
    return jnp.stack(coeffs, -1)


def schur_cohn(coeffs: jax.Array) -> jax.Array:
    """Schur-Cohn (Jury) reflection coefficients of real polynomials ``(..., d + 1)`` (highest
    power first): ``(..., d)``. All roots lie strictly inside the unit circle iff every
    ``|k_i| < 1``. Step: ``k = a_0 / a_d``, ``p <- (p - k p*) / z`` with ``p*`` the reversed
    polynomial."""
    a = coeffs
    ks = []
    for _ in range(coeffs.shape[-1] - 1):
        k = a[..., -1] / a[..., 0]
        ks.append(k)
        a = (a - k[..., None] * a[..., ::-1])[..., :-1]
    return jnp.stack(ks, -1)


def stability_margins(gains: ObserverGains, dt, radius) -> jax.Array:
    """``1 - k_i^2`` of the observer loop's characteristic polynomial scaled by ``radius``
    (``p(r w) / r^d``): (J, d), all > 0 iff every pole has ``|z| < radius``.

    Args:
      gains: observer gains and nominal model; dt: sample time in s; radius: (J,) or ().
    """
    m = loop_matrix(gains, dt)
    c = char_poly(m)
    d = c.shape[-1] - 1
    r = jnp.broadcast_to(jnp.asarray(radius, c.dtype), c.shape[:-1])
    scaled = c / r[..., None] ** jnp.arange(d + 1, dtype=c.dtype)  # coefficient of z^(d-i) over r^i
    k = schur_cohn(scaled)
    return 1.0 - k * k


def controller_radius(params: SimParams) -> jax.Array:
    """Spectral radius of the real plant's PI loop with the nominal joints, (J,): the
    plant's own closed-loop response, which the FDI structure must beat."""
    gains = ObserverGains(k_r=params.controller.kp, k_i=params.controller.ki, model=params.observer.model)
    return spectral_radius(gains, params.dt)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SurrogateSettings:
    """Weights of the objective (numbers: changing them never recompiles).

    Attributes:
      temperature: () ``T`` of the sigmoids in V.
      fa_weight: () ms of delay one expected false alarm per run costs.
      stability_weight: () weight of the stability penalty (ms).
      stability_delta: () width of the penalty band on ``1 - k_i^2``.
      radius: (J,) pole-radius bound ``r_j`` of the observer loop.
    """

    temperature: jax.Array
    fa_weight: jax.Array
    stability_weight: jax.Array
    stability_delta: jax.Array
    radius: jax.Array


def default_radius(params: SimParams, rho_max: float = 0.999, speed_ratio: float = 1.0) -> np.ndarray:
    """``r_j = min(rho_max, rho_ctrl_j ** speed_ratio)`` (J,): stable with margin, and the
    slowest observer mode at least ``speed_ratio`` times faster than the plant's PI loop."""
    check_range("rho_max", rho_max, 0.0, 1.0, lo_open=True, hi_open=True)
    check_range("speed_ratio", speed_ratio, 0.0, None)
    rho_c = np.asarray(controller_radius(_cast(params, jnp.float64) if jax.config.jax_enable_x64 else params), np.float64)
    return np.minimum(rho_max, rho_c**speed_ratio)


def make_settings(params: SimParams, *, temperature=0.02, fa_weight=1e4, stability_weight=1e3, stability_delta=2e-4, rho_max=0.999, speed_ratio=1.0) -> SurrogateSettings:
    """``SurrogateSettings`` with checked values and the radius bound of ``default_radius``."""
    return SurrogateSettings(
        temperature=np.float64(check_positive("temperature", temperature)),
        fa_weight=np.float64(check_positive("fa_weight", fa_weight)),
        stability_weight=np.float64(check_positive("stability_weight", stability_weight)),
        stability_delta=np.float64(check_positive("stability_delta", stability_delta)),
        radius=default_radius(params, rho_max, speed_ratio),
    )


def stability_penalty(params: SimParams, settings: SurrogateSettings) -> jax.Array:
    """``sum relu(delta - margin)^2 / delta^2`` over joints and Schur-Cohn margins: ()."""
    margin = stability_margins(params.observer, params.dt, settings.radius)
    delta = settings.stability_delta
    return jnp.sum(jnp.square(jax.nn.relu(delta - margin) / delta))


# --- streamed surrogate ----------------------------------------------------------------


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SurrogateTerms:
    """Per-scenario accumulators (leading axis B when batched).

    Attributes:
      delay: (J,) expected alarm delay after onset in samples (0 where not faulty).
      delay_mask: (J,) bool, faulty joint with onset in the horizon that was excited.
      peak: (J,) largest window minimum ``w`` while the joint was healthy, V.
    """

    delay: jax.Array
    delay_mask: jax.Array
    peak: jax.Array


def surrogate_rollout(params: SimParams, scenario: Scenario, temperature, n_steps: int, hold: int, block: int) -> SurrogateTerms:
    """One (unbatched) scenario through ``jaxfdi.simulate.step``, accumulating the surrogate.

    Args:
      params: parameters (the traced gains and thresholds inside).
      scenario: one scenario (no batch axis).
      temperature: () sigmoid temperature ``T`` in V.
      n_steps: horizon (static); hold: ``m`` (static); block: checkpoint block length (static).
    """
    consts = (stream_key(scenario.seed), split(scenario.plant), split(params.observer.model))
    state = init_state(params, scenario, consts[0], n_steps)
    n_joints = scenario.theta_start.shape[-1]
    dtype = scenario.theta_start.dtype
    h = params.detector.threshold
    zeros = jnp.zeros(n_joints, dtype)
    acc = dict(window=jnp.zeros((max(hold - 1, 0), n_joints), dtype), log_surv=zeros, delay=zeros, peak=zeros)

    def one(carry, _):
        state, acc, n = carry
        state, sig = step(params, scenario, consts, state, n, n_steps)
        s = sig["stat"]
        win = acc["window"]
        w = jnp.minimum(s, jnp.min(win, 0)) if hold > 1 else s
        z = (w - h) / temperature
        active = n.astype(dtype) * params.dt >= scenario.onset
        faulty = active & (scenario.fault > 0)
        log_surv = acc["log_surv"] + jnp.where(faulty, -jax.nn.softplus(z), 0.0)
        acc = dict(
            window=jnp.concatenate([win[1:], s[None]], 0) if hold > 1 else win,
            log_surv=log_surv,
            delay=acc["delay"] + jnp.where(faulty, jnp.exp(log_surv), 0.0),
            peak=jnp.maximum(acc["peak"], jnp.where(faulty, 0.0, w)),
        )
        return (state, acc, n + 1), None

    def run(carry, length):
        return jax.lax.scan(one, carry, None, length=length)[0]

    block = min(block, n_steps)
    n_blocks, rest = divmod(n_steps, block)
    inner = jax.checkpoint(functools.partial(run, length=block), prevent_cse=False)
    carry = (state, acc, jnp.asarray(0, jnp.int32))
    carry = jax.lax.scan(lambda c, _: (inner(c), None), carry, None, length=n_blocks)[0]
    if rest:
        carry = jax.checkpoint(functools.partial(run, length=rest), prevent_cse=False)(carry)
    final, acc, _ = carry
    mask = final.excited & (scenario.fault > 0) & (final.onset_step < n_steps)
    return SurrogateTerms(delay=jnp.where(mask, acc["delay"], 0.0), delay_mask=mask, peak=acc["peak"])


def objective_terms(params: SimParams, scenarios: Scenario, settings: SurrogateSettings, n_steps: int, hold: int, block: int = 64) -> dict:
    """The surrogate over a (B, ...) batch: dict of () terms.

    ``delay_ms`` mean expected isolation delay per excited faulty joint (ms); ``fa_hazard``
    expected false alarms per run (summed over joints); ``stability`` the loop penalty;
    ``objective`` their weighted sum (see the module docstring). Traceable (jit it).
    """
    run = jax.vmap(surrogate_rollout, in_axes=(None, 0, None, None, None, None))
    terms = run(params, scenarios, settings.temperature, n_steps, hold, block)
    count = jnp.maximum(jnp.sum(terms.delay_mask), 1)
    delay_ms = jnp.sum(terms.delay) / count * params.dt * 1e3
    z = (terms.peak - params.detector.threshold) / settings.temperature
    fa = jnp.mean(jnp.sum(jax.nn.softplus(z), -1))
    stab = stability_penalty(params, settings)
    total = delay_ms + settings.fa_weight * fa + settings.stability_weight * stab
    return dict(objective=total, delay_ms=delay_ms, fa_hazard=fa, stability=stab, peak_max=jnp.max(terms.peak))


def objective(log_params: dict, base: SimParams, scenarios: Scenario, settings: SurrogateSettings, n_steps: int, hold: int, block: int = 64):
    """``(objective (), terms dict)`` as a function of the log parameters (see ``to_log``);
    ``jax.value_and_grad(objective, has_aux=True)`` differentiates it."""
    terms = objective_terms(from_log(base, log_params), scenarios, settings, n_steps, hold, block)
    return terms["objective"], terms


# --- optimisation -----------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class TuneResult:
    """Outcome of ``tune``: ``params`` (the final gains, concrete float64), ``best`` is the same;
    ``history`` a list of per-iteration dicts (iteration, seconds, temperature, objective,
    delay_ms, fa_hazard, stability, peak_max, k_r, k_i, threshold)."""

    params: SimParams
    history: list
    seconds: float
    spectral_radius: np.ndarray


def check_start(params: SimParams, settings: SurrogateSettings) -> None:
    """Raises ``ValueError`` for a start point the tuner cannot use (unstable observer loop,
    non-positive gains or thresholds)."""
    for name, v in (("k_r", params.observer.k_r), ("k_i", params.observer.k_i), ("threshold", params.detector.threshold)):
        check_range(f"start {name}", np.asarray(v, np.float64), 0.0, None, lo_open=True)
    rho = np.asarray(spectral_radius(_cast(params.observer, jnp.float64) if jax.config.jax_enable_x64 else params.observer, params.dt))
    if np.any(rho >= 1.0):
        j = int(np.argmax(rho))
        raise ValueError(f"the starting observer loop is unstable: spectral radius {rho[j]:.6g} >= 1 on joint {j + 1} (lower K_R/K_I)")


def _value_and_grad(base, scenarios, settings, n_steps, hold, block, log_params):
    return jax.value_and_grad(objective, has_aux=True)(log_params, base, scenarios, settings, n_steps, hold, block)


def tune(
    base: SimParams | None = None,
    *,
    arm: Arm | None = None,
    iterations: int = 100,
    budget: float | None = None,
    batch_size: int = 512,
    n_steps: int = 3000,
    seed: int = 0,
    learning_rate: float = 0.05,
    temperature=(0.1, 0.01),
    fa_weight: float = 1e4,
    stability_weight: float = 1e3,
    rho_max: float = 0.999,
    speed_ratio: float = 1.0,
    block: int = 64,
    mismatch: float = 0.05,
    encoder_noise: float = 2e-4,
    fault_free_fraction: float = 0.125,
    dtype=jnp.float32,
    progress: bool = True,
) -> TuneResult:
    """Adam on the log gains and thresholds, one fresh minibatch of scenarios per iteration.

    Args:
      base: the starting parameters (default ``default_params()``); its other fields stay.
      iterations: maximum number of steps; budget: wall-clock limit in s (None: none),
        checked after each step (the first includes compilation).
      batch_size: scenarios per minibatch; the batch cycles through all fault matrices as
        ``sample_scenarios`` does, so ``1/2**J`` of it is fault-free (``fault_free_fraction``
        adds more fault-free runs on top when larger than that).
      n_steps: horizon in samples; seed: minibatch ``i`` uses ``seed * 100003 + i``.
      learning_rate: Adam step in log space (0.05: about 5 % per step).
      temperature: ``(T_start, T_end)`` in V, geometric schedule over the run's progress
        ``max(i / (iterations - 1), elapsed / budget)``, so a budget-limited run still ends cold.
      fa_weight, stability_weight, rho_max, speed_ratio: see ``make_settings``.
      block: checkpoint block length in samples.
      mismatch, encoder_noise: scenario randomisation (as ``sample_scenarios``).
      dtype: float32 (default, fast) or float64.
      progress: show a tqdm bar with the current objective.
    Returns:
      ``TuneResult``; ``params`` (float64 numpy leaves) is the last iterate, or, if that
      breaks the loop bound, the latest iterate that keeps it.
    """
    import optax
    from tqdm import tqdm

    from .scenarios import sample_scenarios
    from .simulate import default_params

    base = default_params() if base is None else base
    arm = Arm() if arm is None else arm
    iterations = check_positive_int("iterations", iterations)
    batch_size = check_positive_int("batch_size", batch_size)
    n_steps = check_positive_int("n_steps", n_steps)
    block = check_positive_int("block", block)
    if budget is not None:
        budget = check_positive("budget (seconds)", budget)
    check_positive("learning_rate", learning_rate)
    t0, t1 = (check_positive("temperature", t) for t in temperature)
    check_range("fault_free_fraction", fault_free_fraction, 0.0, 1.0, hi_open=True)
    settings = make_settings(base, temperature=t0, fa_weight=fa_weight, stability_weight=stability_weight, rho_max=rho_max, speed_ratio=speed_ratio)
    check_start(base, settings)
    hold = int(np.asarray(base.detector.hold))
    n_joints = arm.n_joints

    def minibatch(i):
        s = seed * 100003 + i
        n_extra = max(0, int(round(batch_size * (fault_free_fraction - 1 / 2**n_joints) / (1 - 1 / 2**n_joints))))
        kw = dict(arm=arm, dt=float(base.dt), mismatch=mismatch, encoder_noise=encoder_noise)
        sc = sample_scenarios(batch_size - n_extra, seed=s, **kw)
        if n_extra:
            ff = sample_scenarios(n_extra, seed=s + 7919 * 10007, faults=np.zeros((1, n_joints)), **kw)
            sc = jax.tree_util.tree_map(lambda a, b: np.concatenate([a, b]), sc, ff)
        validate_inputs(arm, base, sc, n_steps)
        return _cast(dataclasses.replace(sc, seed=np.asarray(sc.seed).astype(np.uint32)), dtype)

    devices = jax.local_devices()
    shard = None
    if len(devices) > 1 and batch_size % len(devices) == 0:
        from .parallel import scenario_mesh, shard_scenarios

        mesh = scenario_mesh(devices)
        shard = lambda tree: shard_scenarios(tree, mesh)  # noqa: E731

    grad_fn = jax.jit(_value_and_grad, static_argnums=(3, 4, 5))
    opt = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(learning_rate))
    opt = optax.apply_if_finite(opt, max_consecutive_errors=5)
    base_c = _cast(base, dtype)
    log_params = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), to_log(base))
    opt_state = opt.init(log_params)
    history = []
    start = time.perf_counter()
    bar = tqdm(total=iterations, desc="tune", dynamic_ncols=True, disable=not progress)
    try:
        for i in range(iterations):
            frac = i / max(iterations - 1, 1)
            if budget is not None:
                frac = min(1.0, max(frac, (time.perf_counter() - start) / budget))
            temp = t0 * (t1 / t0) ** frac
            sett = _cast(dataclasses.replace(settings, temperature=np.float64(temp)), dtype)
            sc = minibatch(i)
            if shard is not None:
                sc = shard(sc)
            (value, terms), grads = grad_fn(base_c, sc, sett, n_steps, hold, block, log_params)
            updates, opt_state = opt.update(grads, opt_state, log_params)
            current = {k: np.exp(np.asarray(v, np.float64)) for k, v in log_params.items()}
            log_params = optax.apply_updates(log_params, updates)
            rec = dict(iteration=i, seconds=time.perf_counter() - start, temperature=temp, **{k: float(v) for k, v in terms.items()}, **{k: v.tolist() for k, v in current.items()})
            history.append(rec)
            bar.update()
            bar.set_postfix(obj=f"{rec['objective']:.4g}", delay=f"{rec['delay_ms']:.1f}ms", fa=f"{rec['fa_hazard']:.2g}", T=f"{temp:.3g}")
            if budget is not None and rec["seconds"] >= budget:
                break
    finally:
        bar.close()
    final = {k: np.exp(np.asarray(v, np.float64)) for k, v in log_params.items()}
    # the last iterate, unless it breaks the loop bound (the penalty is soft): then the
    # latest iterate that keeps it (at worst the start, when the start is inside it)
    feasible = lambda g: bool(np.all(loop_radii(base, g["k_r"], g["k_i"]) < np.asarray(settings.radius)))  # noqa: E731
    if not feasible(final):
        for rec in reversed(history):
            if feasible({k: np.asarray(rec[k]) for k in TRAINABLE}):
                final = {k: np.asarray(rec[k], np.float64) for k in TRAINABLE}
                break
    params = with_gains(base, final["k_r"], final["k_i"], final["threshold"])
    rho = np.asarray(spectral_radius(params.observer, params.dt))
    return TuneResult(params=params, history=history, seconds=time.perf_counter() - start, spectral_radius=rho)


# --- hard evaluation and baselines -------------------------------------------------------


def evaluation_batches(n_faulty: int, n_fault_free: int, *, seed: int = 12345, arm: Arm | None = None, mismatch: float = 0.05, encoder_noise: float = 2e-4):
    """Held-out batches: ``(faulty, fault_free)`` scenarios. The faulty batch cycles through
    the ``2**J - 1`` non-zero binary fault matrices; the fault-free one has noise and
    mismatch like the rest."""
    from .faults import all_fault_matrices
    from .scenarios import sample_scenarios

    arm = Arm() if arm is None else arm
    faults = all_fault_matrices(arm.n_joints)[1:]
    kw = dict(arm=arm, mismatch=mismatch, encoder_noise=encoder_noise)
    faulty = sample_scenarios(n_faulty, seed=seed, faults=faults, **kw)
    free = sample_scenarios(n_fault_free, seed=seed + 1, faults=np.zeros((1, arm.n_joints)), **kw)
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
    detectable = g(m_faulty, "faulty") & ~g(m_faulty, "undetectable")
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
    )


def hard_score(metrics, n_steps: int, dt: float) -> float:
    """Search criterion on hard metrics of one mixed batch: mean isolation delay in ms of the
    detectable faulty runs, a run not correctly isolated costing the whole horizon; ``inf``
    when any run raised a false alarm."""
    m = {k: np.asarray(v) for k, v in vars(metrics).items()}
    if m["false_alarm"].any():
        return float("inf")
    detectable = m["faulty"] & ~m["undetectable"]
    delay = np.where(m["isolation_correct"], m["isolation_delay"], n_steps * dt) * 1e3
    return float(delay[detectable].mean()) if detectable.any() else float("inf")


def search(candidates, base: SimParams, scenarios: Scenario, *, n_steps: int = 3000, budget: float | None = None, radius=None, progress: bool = True, desc: str = "search", arm: Arm | None = None) -> dict:
    """Evaluates ``candidates`` (an iterable of ``(k_r, k_i, threshold)``) with the hard
    simulator on ``scenarios`` until the iterable or the wall-clock ``budget`` (s) runs out.

    Candidates whose observer loop breaks the same bound as the gradient tuner
    (spectral radius ``>= radius``, (J,) or (); default ``default_radius(base)``: stable with
    margin and faster than the plant's PI loop) are skipped without simulating. Returns
    ``dict(params, score, evaluated, skipped, seconds, history)`` for the best ``hard_score``."""
    from tqdm import tqdm

    from .simulate import simulate

    radius = default_radius(base) if radius is None else np.asarray(radius, np.float64)
    best, best_score, history, skipped = None, float("inf"), [], 0
    start = time.perf_counter()
    with tqdm(desc=desc, dynamic_ncols=True, disable=not progress) as bar:
        for k_r, k_i, h in candidates:
            p = with_gains(base, k_r, k_i, h)
            if np.any(loop_radii(base, p.observer.k_r, p.observer.k_i) >= radius):
                skipped += 1
                if budget is not None and time.perf_counter() - start >= budget:
                    break
                continue
            metrics = jax.device_get(simulate(scenarios, arm=arm, params=p, n_steps=n_steps))
            score = hard_score(metrics, n_steps, float(base.dt))
            history.append(dict(seconds=time.perf_counter() - start, score=score, k_r=np.broadcast_to(k_r, 3).tolist(), k_i=np.broadcast_to(k_i, 3).tolist(), threshold=np.broadcast_to(h, 3).tolist()))
            if score < best_score:
                best, best_score = p, score
            bar.update()
            bar.set_postfix(best=f"{best_score:.4g}ms")
            if budget is not None and time.perf_counter() - start >= budget:
                break
    return dict(params=best, score=best_score, evaluated=len(history), skipped=skipped, seconds=time.perf_counter() - start, history=history)


def random_candidates(seed: int, n_joints: int = 3, k_r=(5.0, 2000.0), ratio=(2.0, 40.0), threshold=(0.1, 2.0)):
    """Endless log-uniform per-joint candidates ``(k_r (J,), k_i (J,), h (J,))``, with
    ``k_i = ratio * k_r`` (``ratio`` in 1/s: where the loop's slowest mode sits)."""
    rng = np.random.default_rng(seed)
    lu = lambda r: np.exp(rng.uniform(np.log(r[0]), np.log(r[1]), n_joints))  # noqa: E731
    while True:
        k = lu(k_r)
        yield k, k * lu(ratio), lu(threshold)


def grid_candidates(n_per_axis: int, k_r=(5.0, 2000.0), ratio=(2.0, 40.0), threshold=(0.1, 2.0)):
    """A log-spaced ``n^3`` grid ``(k_r, k_i = ratio k_r, h)``, scalars shared by all joints."""
    axes = [np.geomspace(lo, hi, n_per_axis) for lo, hi in (k_r, ratio, threshold)]
    return [(a, a * b, c) for a in axes[0] for b in axes[1] for c in axes[2]]


def loop_radii(base: SimParams, k_r, k_i) -> np.ndarray:
    """Spectral radii of the observer loop (``observer.loop_matrix``) for many gain sets at
    once, on the host: ``k_r, k_i (..., J)`` -> (..., J)."""
    a = np.asarray(base.observer.model.a, np.float64)
    b = np.asarray(base.observer.model.b, np.float64)
    k_r = np.asarray(k_r, np.float64)[..., None]
    k_i = np.asarray(k_i, np.float64)[..., None]
    n = a.shape[-1]
    shape = np.broadcast_shapes(k_r.shape[:-1], a.shape[:-2])
    m = np.zeros(shape + (n + 1, n + 1))
    m[..., :n, :n] = a
    m[..., :n, 0] -= b * k_r
    m[..., :n, n] = b * k_i
    m[..., n, 0] = -float(base.dt)
    m[..., n, n] = 1.0
    return np.abs(np.linalg.eigvals(m)).max(-1)


def n_feasible(candidates, base: SimParams, radius=None) -> int:
    """How many of ``candidates`` satisfy the observer-loop bound of ``search``."""
    radius = default_radius(base) if radius is None else np.asarray(radius, np.float64)
    j = np.shape(base.observer.k_r)
    k_r = np.stack([np.broadcast_to(c[0], j) for c in candidates])
    k_i = np.stack([np.broadcast_to(c[1], j) for c in candidates])
    return int(np.all(loop_radii(base, k_r, k_i) < radius, -1).sum())


__all__ = [
    "SurrogateSettings",
    "SurrogateTerms",
    "TuneResult",
    "char_poly",
    "check_start",
    "controller_radius",
    "default_radius",
    "evaluation_batches",
    "from_log",
    "grid_candidates",
    "hard_score",
    "hard_statistics",
    "make_settings",
    "loop_radii",
    "n_feasible",
    "objective",
    "objective_terms",
    "random_candidates",
    "schur_cohn",
    "search",
    "stability_margins",
    "stability_penalty",
    "surrogate_rollout",
    "to_log",
    "tune",
    "with_gains",
]
