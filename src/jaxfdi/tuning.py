"""Gradient tuning of the FDI gains ``K_R``, ``K_I`` (eq. 4), the adaptive-threshold gains
``a`` and the thresholds ``h``.

The paper asks that the FDI structure be asymptotically stable and respond faster than the
real plant (section 2); within those limits we want the gains that isolate a blocked joint
fastest under sensor noise and plant mismatch, without false alarms. The hard detector
(``s > h`` for ``m`` consecutive samples) has zero gradient almost everywhere, so the
optimiser works on a smooth surrogate, and the hard detector stays the judge
(``hard_statistics``).

**Surrogate** (per scenario, streamed inside one ``lax.scan``, no stored trajectory). The
hard rule "``s > h`` on the last ``m`` samples" is exactly "``w_n > h``" for the running
window minimum ``w_n = min(s_{n-m+1}, ..., s_n)`` (``s`` = the simulator's statistic
``|x_c1| - a e``, samples before the start count as 0). Each joint alarms at sample ``n`` with
probability ``p_n = sigmoid((w_n - h) / T)``, independently, so

* *isolation delay* of a faulty joint (own alarm after onset ``n_f``): survival
  ``S_n = prod_{k=n_f}^{n} (1 - p_k)`` (accumulated as ``log S`` with ``-softplus``). A run
  is isolated when its last faulty joint alarms, so the run's *isolation delay* (the hard
  ``Metrics.isolation_delay``) has survival ``U_n = 1 - prod_{j faulty} (1 - S_jn)`` and
  expectation ``E[D] = Ts sum_{n >= n_f} U_n`` (truncated at the horizon: a miss costs the
  rest of the run). As ``T -> 0`` it is exactly the hard isolation delay. The objective
  averages it over the runs whose faulty joints were all excited (``Metrics.excited``; the
  ~1 % of runs with an unexcited faulty joint carry no information on that joint), in ms;
* *false alarms* as a chance constraint: the hard rule raises a false alarm on a healthy
  joint of a run iff that run's peak window minimum ``c = max_n w_n`` exceeds ``h``, so the
  threshold that allows a false-alarm rate ``alpha`` per run is the ``1 - alpha_j`` quantile
  of ``c`` over noisy fault-free runs (``alpha_j = 1 - (1 - alpha)^(1/J)`` per joint). Those
  runs (``fault_free_runs``) move like the sampler's scenarios and, half of them, like the
  supervisor's re-plans (up to 2.5 rad/s): the thresholds must hold for every commanded
  motion, re-plans included (calibrated on the sampler's moves alone, 28 % of the
  supervised faulty runs raised a false alarm during the re-plan). The
  thresholds are therefore not free parameters but a differentiable function of the gains:
  ``c`` is the maximum of a long, weakly correlated noise/mismatch sequence, close to a
  Gumbel law, and its quantile by the method of moments is ``h_j = mean(c_j) + z std(c_j)``
  with ``z = sqrt(6)/pi (-log(-log(1 - alpha_j)) - euler_gamma)`` (``tail_threshold``), taken
  over the fault-free runs of each minibatch. The optimiser then minimises the delay *at a
  fixed false-alarm rate*: a gain that amplifies noise pays through a higher ``h``. (A
  penalty on the peak instead, the first formulation, kept ``h`` a few ``T`` above the
  minibatch's largest peak: no false alarm in 4096 held-out runs, but a 17 % longer mean
  isolation delay, 9.2 against 7.9 ms.) After the last step
  ``calibrate_thresholds`` replaces the Gumbel estimate by the empirical quantile of ``c`` on
  many fresh fault-free runs (forward only, 65536 by default), which needs no law;
* *stability and speed*: the discrete observer loop (``observer.loop_matrix``) must have all
  poles inside the radius ``r_j = min(rho_max, rho_ctrl_j ** speed_ratio)``, where
  ``rho_ctrl`` is the spectral radius of the real plant's PI loop (the same structure with
  ``kp, ki``, i.e. the plant's own closed-loop response): ``rho <= rho_ctrl`` means the
  slowest observer mode decays at least as fast as the plant's slowest closed-loop mode.
  ``eigvals`` has ill-conditioned gradients at repeated roots, so the constraint is the
  Schur-Cohn (Jury) test of the characteristic polynomial of the loop matrix scaled by
  ``r``: ``p(r w)`` is stable iff every reflection coefficient has ``|k_i| < 1``; the
  penalty is ``sum relu(delta - (1 - k_i^2))^2 / delta^2`` (zero well inside, smooth).

``objective = delay_ms + stability_weight * stability_penalty``, with ``delay_ms`` taken at
the thresholds ``h(K_R, K_I)`` above.

**Temperature schedule.** ``T`` (V) falls geometrically from ``temperature[0]`` to
``temperature[1]`` over the iterations. A warm start (``T ~ 0.1 V``, a few ms of the
rising ``x_c1`` after a block) gives smooth, low-variance gradients where the hard
objective is piecewise constant; the cold end (``T ~ 0.01 V``) makes the surrogate close to
the hard detector. The Adam step decays on a cosine to a tenth over the same progress.

**Memory.** The scan is nested: an outer scan over blocks of ``block`` samples, each block a
``jax.checkpoint``-ed inner scan, so reverse mode stores one carry per block and recomputes
the inside: memory ~ ``B (N / block + block)`` carries, not ``B N``.

The gains are optimised as logarithms (they stay positive), ``a`` as a logit (it stays in
(0, 1)), with optax Adam on freshly
sampled minibatches: faulty runs over the ``2**J - 1`` non-zero fault matrices for the
delay, fault-free runs for the thresholds.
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
from .detection import excitation
from .observer import ObserverGains, loop_matrix, spectral_radius
from .plant import split
from .sensors import stream_key
from .simulate import SimParams, Scenario, cast_floats, init_state, step, validate_inputs

TRAINABLE = ("k_r", "k_i", "effort_gain")
# fault-free runs for the thresholds: half move like ``sample_scenarios`` (1-2 s moves),
# half like the supervisor's re-plans (the longest joint move at a mean speed up to
# ``Supervisor.speed``, at least ``Supervisor.min_duration``): the thresholds must hold for
# every motion the arm is commanded, re-plans included
REPLAN_SPEEDS = (0.5, 2.5)  # rad/s
REPLAN_MIN_DURATION = 0.25  # s
# the adaptive-threshold gain is optimised as a logit, kept inside (EFFORT_FLOOR, 1)
EFFORT_FLOOR = 1e-3


# --- parameters ----------------------------------------------------------------------


def to_log(params: SimParams) -> dict:
    """The tuned parameters of ``params`` in unconstrained form, each (J,): ``log K_R``,
    ``log K_I`` and ``logit a`` of the adaptive-threshold gain (``a`` floored at ``EFFORT_FLOOR``)."""
    a = jnp.clip(jnp.asarray(params.detector.effort_gain), EFFORT_FLOOR, 1.0 - EFFORT_FLOOR)
    return dict(k_r=jnp.log(jnp.asarray(params.observer.k_r)), k_i=jnp.log(jnp.asarray(params.observer.k_i)), effort_gain=jnp.log(a) - jnp.log1p(-a))


def natural(log_params: dict) -> dict:
    """``to_log``'s inverse on the numbers, for the keys present (traceable)."""
    inverse = dict(k_r=jnp.exp, k_i=jnp.exp, effort_gain=jax.nn.sigmoid)
    return {k: inverse[k](v) for k, v in log_params.items()}


def current_values(base: SimParams) -> dict:
    """The ``TRAINABLE`` numbers of ``base`` as float64 arrays (J,)."""
    return dict(k_r=np.asarray(base.observer.k_r, np.float64), k_i=np.asarray(base.observer.k_i, np.float64),
                effort_gain=np.asarray(base.detector.effort_gain, np.float64))


def from_log(base: SimParams, log_params: dict) -> SimParams:
    """``base`` with those of ``K_R``, ``K_I`` (V/rad, V/(rad s)) and ``a`` that ``log_params``
    holds (``to_log`` form) replaced."""
    nat = natural(log_params)
    obs = dataclasses.replace(base.observer, k_r=nat.get("k_r", base.observer.k_r), k_i=nat.get("k_i", base.observer.k_i))
    det = dataclasses.replace(base.detector, effort_gain=nat.get("effort_gain", base.detector.effort_gain))
    return dataclasses.replace(base, observer=obs, detector=det)


def with_threshold(params: SimParams, threshold) -> SimParams:
    """``params`` with the thresholds ``h`` (V, (J,), may be traced) replaced."""
    return dataclasses.replace(params, detector=dataclasses.replace(params.detector, threshold=threshold))


def with_gains(base: SimParams, k_r, k_i, threshold, effort_gain=None) -> SimParams:
    """``base`` with new concrete gains, thresholds and (unless None) adaptive-threshold
    gains (each broadcast to (J,), float64)."""
    n = np.shape(base.observer.k_r)
    f = lambda v: np.broadcast_to(np.asarray(v, np.float64), n).copy()  # noqa: E731
    det = dataclasses.replace(base.detector, threshold=f(threshold))
    if effort_gain is not None:
        det = dataclasses.replace(det, effort_gain=f(effort_gain))
    return dataclasses.replace(base, observer=dataclasses.replace(base.observer, k_r=f(k_r), k_i=f(k_i)), detector=det)


def fault_free_runs(n: int, *, seed: int, arm: Arm | None = None, **sample_kw) -> Scenario:
    """``n`` noisy fault-free scenarios for the thresholds: the even rows as
    ``sample_scenarios``, the odd rows re-timed like the supervisor's re-plan moves
    (duration ``max(REPLAN_MIN_DURATION, max_j |goal_j - start_j| / v)``, ``v ~ U(REPLAN_SPEEDS)``)."""
    from .scenarios import sample_scenarios

    arm = Arm() if arm is None else arm
    sc = sample_scenarios(n, seed=seed, arm=arm, faults=np.zeros((1, arm.n_joints)), **sample_kw)
    rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
    span = np.max(np.abs(np.asarray(sc.theta_goal) - np.asarray(sc.theta_start)), axis=-1)
    fast = np.maximum(REPLAN_MIN_DURATION, span / rng.uniform(*REPLAN_SPEEDS, n))
    return dataclasses.replace(sc, move_duration=np.where(np.arange(n) % 2 == 1, fast, np.asarray(sc.move_duration)))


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


def default_radius(params: SimParams, rho_max: float = 0.999, speed_ratio: float = 1.0) -> np.ndarray:
    """``r_j = min(rho_max, rho_ctrl_j ** speed_ratio)`` (J,): stable with margin, and the
    slowest observer mode at least ``speed_ratio`` times faster than the plant's PI loop."""
    check_range("rho_max", rho_max, 0.0, 1.0, lo_open=True, hi_open=True)
    check_range("speed_ratio", speed_ratio, 0.0, None)
    rho_c = np.asarray(controller_radius(cast_floats(params, jnp.float64) if jax.config.jax_enable_x64 else params), np.float64)
    return np.minimum(rho_max, rho_c**speed_ratio)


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


def min_calibration_runs(false_alarm_rate: float, n_joints: int) -> int:
    """Fewest fault-free runs whose ``1 - alpha_j`` quantile has one run above it per joint."""
    return int(np.ceil(1.0 / per_joint_rate(false_alarm_rate, n_joints)))


def check_false_alarm_rate(false_alarm_rate: float) -> float:
    """The target false-alarm rate per fault-free run must lie in (0, 0.5)."""
    check_range("false_alarm_rate", false_alarm_rate, 0.0, 0.5, lo_open=True, hi_open=True)
    return float(false_alarm_rate)


def make_settings(params: SimParams, *, temperature=0.02, false_alarm_rate=2.5e-4, stability_weight=1e3, stability_delta=2e-4, rho_max=0.999, speed_ratio=1.0) -> SurrogateSettings:
    """``SurrogateSettings`` with checked values, the Gumbel factor of ``false_alarm_rate``
    (per fault-free run, all joints together) and the radius bound of ``default_radius``."""
    n_joints = int(np.shape(params.observer.k_r)[-1])
    return SurrogateSettings(
        temperature=np.float64(check_positive("temperature", temperature)),
        tail_z=np.float64(tail_factor(check_false_alarm_rate(false_alarm_rate), n_joints)),
        stability_weight=np.float64(check_positive("stability_weight", stability_weight)),
        stability_delta=np.float64(check_positive("stability_delta", stability_delta)),
        radius=default_radius(params, rho_max, speed_ratio),
        threshold_scale=np.ones(n_joints),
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
      run_delay: () expected isolation delay of the run (its last faulty joint's alarm), samples.
      run_mask: () bool, a faulty run with onset in the horizon whose faulty joints were all excited.
      peak: (J,) largest window minimum ``w`` while the joint was healthy, V.
    """

    run_delay: jax.Array
    run_mask: jax.Array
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
    acc = dict(window=jnp.zeros((max(hold - 1, 0), n_joints), dtype), log_surv=zeros, run_delay=jnp.zeros((), dtype), peak=zeros)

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
        # P(every faulty joint has alarmed) = prod (1 - S_j); -expm1 keeps 1 - S exact near S = 1
        all_alarmed = jnp.prod(jnp.where(faulty, -jnp.expm1(log_surv), 1.0))
        acc = dict(
            window=jnp.concatenate([win[1:], s[None]], 0) if hold > 1 else win,
            log_surv=log_surv,
            run_delay=acc["run_delay"] + jnp.where(jnp.any(faulty), 1.0 - all_alarmed, 0.0),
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
    faulty = scenario.fault > 0
    run_mask = jnp.any(faulty) & (final.onset_step < n_steps) & jnp.all(excitation(params.detector, final.signature) | ~faulty)
    return SurrogateTerms(run_delay=jnp.where(run_mask, acc["run_delay"], 0.0), run_mask=run_mask, peak=acc["peak"])


_rollouts = jax.vmap(surrogate_rollout, in_axes=(None, 0, None, None, None, None))


def objective_terms(params: SimParams, faulty: Scenario, fault_free: Scenario, settings: SurrogateSettings, n_steps: int, hold: int, block: int = 64) -> dict:
    """The surrogate over a (B, ...) batch of faulty runs and an (R, ...) batch of fault-free
    runs (``R >= 2``): dict of terms. Traceable (jit it).

    ``threshold`` (J,) the Gumbel thresholds ``h(K_R, K_I)`` from the fault-free peaks (V);
    ``delay_ms`` () mean expected isolation delay of the runs (``SurrogateTerms.run_mask``)
    at those thresholds (ms); ``stability`` () the loop penalty; ``objective`` () their weighted sum;
    ``peak_max`` () largest healthy window minimum over both batches (V) and
    ``fa_faulty`` () the fraction of faulty runs with a healthy joint or a pre-onset sample
    over ``h`` (hard count, a diagnostic: no gradient).
    """
    free = _rollouts(params, fault_free, settings.temperature, n_steps, hold, block)
    h = tail_threshold(free.peak, settings.tail_z) * settings.threshold_scale
    terms = _rollouts(with_threshold(params, h), faulty, settings.temperature, n_steps, hold, block)
    count = jnp.maximum(jnp.sum(terms.run_mask), 1)
    delay_ms = jnp.sum(terms.run_delay) / count * params.dt * 1e3
    stab = stability_penalty(params, settings)
    total = delay_ms + settings.stability_weight * stab
    fa_faulty = jnp.mean(jnp.any(terms.peak > jax.lax.stop_gradient(h), -1).astype(delay_ms.dtype))
    peak_max = jnp.maximum(jnp.max(terms.peak), jnp.max(free.peak))
    return dict(objective=total, delay_ms=delay_ms, stability=stab, threshold=h, peak_max=peak_max, fa_faulty=fa_faulty)


def objective(log_params: dict, base: SimParams, faulty: Scenario, fault_free: Scenario, settings: SurrogateSettings, n_steps: int, hold: int, block: int = 64):
    """``(objective (), terms dict)`` as a function of the log gains (see ``to_log``);
    ``jax.value_and_grad(objective, has_aux=True)`` differentiates it."""
    terms = objective_terms(from_log(base, log_params), faulty, fault_free, settings, n_steps, hold, block)
    return terms["objective"], terms


def window_peaks(params: SimParams, scenarios: Scenario, n_steps: int, *, chunk: int = 8192, progress: bool = False) -> np.ndarray:
    """Per-run peak window minimum ``c = max_n min(s_{n-m+1..n})`` of every joint while
    healthy (V), (B, J): the smallest ``h`` at which the hard rule would raise a false alarm
    on that joint. Forward only, in chunks of ``chunk`` runs (the last one padded, so one
    compilation), sharded over the local devices."""
    from tqdm import tqdm

    from .parallel import pad_to, scenario_mesh, shard_scenarios

    hold = int(np.asarray(params.detector.hold))
    n = int(np.shape(scenarios.seed)[0])
    devices = jax.local_devices()
    chunk = min(chunk, n)
    chunk = -(-chunk // len(devices)) * len(devices)
    mesh = scenario_mesh(devices) if len(devices) > 1 else None
    fn = _peaks_fn(n_steps, hold)
    out = []
    for lo in tqdm(range(0, n, chunk), desc="calibrate", dynamic_ncols=True, disable=not progress):
        part = pad_to(jax.tree_util.tree_map(lambda a, lo=lo: a[lo:lo + chunk], scenarios), chunk)
        if mesh is not None:
            part = shard_scenarios(part, mesh)
        out.append(np.asarray(fn(params, part))[: min(chunk, n - lo)])
    return np.concatenate(out)


@functools.lru_cache(maxsize=8)
def _peaks_fn(n_steps: int, hold: int):
    return jax.jit(lambda p, sc: _rollouts(p, sc, jnp.asarray(1.0, sc.theta_start.dtype), n_steps, hold, n_steps).peak)


def calibrate_thresholds(params: SimParams, *, false_alarm_rate: float = 2.5e-4, n_runs: int = 65536, n_steps: int = 3000, seed: int = 0,
                         arm: Arm | None = None, mismatch: float = 0.05, encoder_noise: float = 2e-4, dtype=jnp.float32, progress: bool = True) -> dict:
    """Empirical false-alarm calibration of the thresholds for the gains of ``params``.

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
        raise ValueError(f"calibration n_runs must be at least {min_calibration_runs(alpha, arm.n_joints)} for false_alarm_rate {alpha:g} (one run above the threshold per joint), got {n_runs}")
    a_j = per_joint_rate(alpha, arm.n_joints)
    t0 = time.perf_counter()
    free = fault_free_runs(n_runs, seed=seed, arm=arm, dt=float(params.dt), mismatch=mismatch, encoder_noise=encoder_noise)
    validate_inputs(arm, params, free, n_steps)
    free = cast_floats(dataclasses.replace(free, seed=np.asarray(free.seed).astype(np.uint32)), dtype)
    peaks = window_peaks(cast_floats(params, dtype), free, n_steps, progress=progress).astype(np.float64)
    h = np.quantile(peaks, 1.0 - a_j, axis=0, method="higher")
    over = peaks > h
    gumbel = np.asarray(tail_threshold(peaks, tail_factor(alpha, arm.n_joints)))
    return dict(threshold=h, exceed=over.sum(0), false_alarm_rate_calibration=float(over.any(-1).mean()), n_runs=n_runs,
                false_alarm_rate=alpha, pool_gumbel_threshold=gumbel, seconds=time.perf_counter() - t0)


# --- optimisation -----------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class TuneResult:
    """Outcome of ``tune``: ``params`` (the final gains with the calibrated thresholds,
    concrete float64); ``history`` a list of per-iteration dicts (iteration, seconds,
    temperature, learning_rate, objective, delay_ms, stability, peak_max, fa_faulty, k_r, k_i, threshold:
    the scaled Gumbel thresholds of that iterate, threshold_scale, scenario_steps: simulated
    so far); ``seconds`` the whole run, calibration included; ``calibration`` the dict of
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
    for name, v in (("k_r", params.observer.k_r), ("k_i", params.observer.k_i)):
        check_range(f"start {name}", np.asarray(v, np.float64), 0.0, None, lo_open=True)
    rho = np.asarray(spectral_radius(cast_floats(params.observer, jnp.float64) if jax.config.jax_enable_x64 else params.observer, params.dt))
    if np.any(rho >= 1.0):
        j = int(np.argmax(rho))
        raise ValueError(f"the starting observer loop is unstable: spectral radius {rho[j]:.6g} >= 1 on joint {j + 1} (lower K_R/K_I)")


def _value_and_grad(base, faulty, fault_free, settings, n_steps, hold, block, log_params):
    return jax.value_and_grad(objective, has_aux=True)(log_params, base, faulty, fault_free, settings, n_steps, hold, block)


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
    false_alarm_rate: float = 2.5e-4,
    calibration_runs: int = 65536,
    stability_weight: float = 1e3,
    rho_max: float = 0.999,
    speed_ratio: float = 1.0,
    block: int = 64,
    mismatch: float = 0.05,
    encoder_noise: float = 2e-4,
    fault_free_fraction: float = 0.25,
    trainable: tuple = TRAINABLE,
    recalibrate_every: int = 40,
    recalibrate_runs: int = 24000,
    dtype=jnp.float32,
    progress: bool = True,
) -> TuneResult:
    """Adam on the log gains, one fresh minibatch of scenarios per iteration, then the
    empirical threshold calibration.

    Args:
      base: the starting parameters (default ``default_params()``); its other fields stay
        (its thresholds are not used: they follow from the gains).
      iterations: maximum number of steps; budget: wall-clock limit of the optimisation in s
        (None: none), checked after each step (the first includes compilation); the
        calibration comes on top and is counted in ``TuneResult.seconds``.
      batch_size: scenarios per minibatch: a ``fault_free_fraction`` of them (at least 2)
        fault-free, for the thresholds, the rest cycling through the ``2**J - 1`` non-zero
        fault matrices, for the delay.
      n_steps: horizon in samples; seed: minibatch ``i`` uses ``seed * 100003 + i``, the
        calibration ``seed * 100003 + 99991`` (other runs than every minibatch).
      learning_rate: Adam step in log space at the start (0.05: about 5 % per step); it
        decays on a cosine to a tenth of that over the run's progress (below), so the last
        iterate settles instead of jittering with the minibatch noise.
      temperature: ``(T_start, T_end)`` in V, geometric schedule over the run's progress
        ``max(i / (iterations - 1), elapsed / budget)``, so a budget-limited run still ends cold.
      false_alarm_rate: target false alarms per noisy fault-free run (all joints together),
        for the Gumbel thresholds of the optimisation and for the final calibration.
      calibration_runs: fault-free runs of the final calibration (0: keep the Gumbel
        thresholds of the last iterate).
      stability_weight, rho_max, speed_ratio: see ``make_settings``.
      block: checkpoint block length in samples.
      mismatch, encoder_noise: scenario randomisation (as ``sample_scenarios``).
      trainable: the parameters optimised, a subset of ``TRAINABLE`` (per joint each); the
        others keep ``base``'s values.
      recalibrate_every, recalibrate_runs: every ``recalibrate_every`` iterations (0: never)
        the current iterate's thresholds are calibrated empirically on ``recalibrate_runs``
        fresh fault-free runs (forward only) and the ratio of that quantile to the Gumbel
        moment estimate on the same runs scales the minibatch thresholds until the next one
        (``SurrogateSettings.threshold_scale``). A few hundred fault-free runs per minibatch
        cannot see a per-joint tail of 1e-4: uncorrected, the estimate is optimistic by a
        factor that depends on the gains, and the optimiser drifts to where it is most
        optimistic (measured: Gumbel thresholds 0.06 / 0.04 / 0.02 V where the calibration
        found 0.10 / 0.09 / 0.05 V, and a held-out delay 28 % worse than the start).
      dtype: float32 (default, fast) or float64.
      progress: show tqdm bars with the current objective.
    Returns:
      ``TuneResult``; ``params`` (float64 numpy leaves) holds the last iterate, or, if that
      breaks the loop bound, the latest iterate that keeps it, with calibrated thresholds.
    """
    import optax
    from tqdm import tqdm

    from .faults import all_fault_matrices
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
    check_range("fault_free_fraction", fault_free_fraction, 0.0, 1.0, lo_open=True, hi_open=True)
    check_range("calibration_runs", calibration_runs, 0, None)
    trainable = tuple(trainable)
    if not trainable or not set(trainable) <= set(TRAINABLE):
        raise ValueError(f"trainable must be a non-empty subset of {TRAINABLE}, got {trainable}")
    n_free = max(2, int(round(batch_size * fault_free_fraction)))
    if batch_size - n_free < 1:
        raise ValueError(f"batch_size must be at least {n_free + 1} ({n_free} fault-free runs for the thresholds and one faulty run), got {batch_size}")
    settings = make_settings(base, temperature=t0, false_alarm_rate=false_alarm_rate, stability_weight=stability_weight, rho_max=rho_max, speed_ratio=speed_ratio)
    if 0 < calibration_runs < min_calibration_runs(false_alarm_rate, arm.n_joints):  # checked before the long optimisation
        raise ValueError(f"calibration_runs must be 0 or at least {min_calibration_runs(false_alarm_rate, arm.n_joints)} for false_alarm_rate {false_alarm_rate:g}, got {calibration_runs}")
    check_range("recalibrate_every", recalibrate_every, 0, None)
    if recalibrate_every and recalibrate_runs < min_calibration_runs(false_alarm_rate, arm.n_joints):
        raise ValueError(f"recalibrate_runs must be at least {min_calibration_runs(false_alarm_rate, arm.n_joints)} for false_alarm_rate {false_alarm_rate:g}, got {recalibrate_runs}")
    check_start(base, settings)
    hold = int(np.asarray(base.detector.hold))
    faults = all_fault_matrices(arm.n_joints)[1:]
    kw = dict(arm=arm, dt=float(base.dt), mismatch=mismatch, encoder_noise=encoder_noise)

    devices = jax.local_devices()
    mesh = None
    if len(devices) > 1 and batch_size % len(devices) == 0 and n_free % len(devices) == 0:
        from .parallel import scenario_mesh, shard_scenarios

        mesh = scenario_mesh(devices)

    def prepare(sc):
        validate_inputs(arm, base, sc, n_steps)
        sc = cast_floats(dataclasses.replace(sc, seed=np.asarray(sc.seed).astype(np.uint32)), dtype)
        return shard_scenarios(sc, mesh) if mesh is not None else sc

    def minibatch(i):
        s = seed * 100003 + i
        faulty = sample_scenarios(batch_size - n_free, seed=s, faults=faults, **kw)
        free = fault_free_runs(n_free, seed=s + 7919 * 10007, **kw)
        return prepare(faulty), prepare(free)

    grad_fn = jax.jit(_value_and_grad, static_argnums=(4, 5, 6))
    opt = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(learning_rate))
    opt = optax.apply_if_finite(opt, max_consecutive_errors=5)

    @jax.jit  # one dispatch instead of dozens of small eager optax ops per step
    def opt_step(grads, opt_state, log_params, lr_scale):
        updates, opt_state = opt.update(grads, opt_state, log_params)
        updates = jax.tree_util.tree_map(lambda u: u * lr_scale, updates)
        return optax.apply_updates(log_params, updates), opt_state

    base_c = cast_floats(base, dtype)
    log_params = {k: jnp.asarray(v, dtype) for k, v in to_log(base).items() if k in trainable}
    fixed = current_values(base)
    opt_state = opt.init(log_params)
    history = []
    sim_steps = 0  # simulated scenario-steps so far (forward; a gradient step counts its batch once)
    start = time.perf_counter()
    bar = tqdm(total=iterations, desc="tune", dynamic_ncols=True, disable=not progress)
    try:
        for i in range(iterations):
            frac = i / max(iterations - 1, 1)
            if budget is not None:
                frac = min(1.0, max(frac, (time.perf_counter() - start) / budget))
            temp = t0 * (t1 / t0) ** frac
            current = {k: np.asarray(v, np.float64) for k, v in (fixed | natural(jax.device_get(log_params))).items()}
            if recalibrate_every and i % recalibrate_every == 0:
                p_now = with_gains(base, current["k_r"], current["k_i"], base.detector.threshold, current["effort_gain"])
                cal = calibrate_thresholds(p_now, false_alarm_rate=false_alarm_rate, n_runs=recalibrate_runs, n_steps=n_steps, seed=seed * 100003 + 50000 + i,
                                           arm=arm, mismatch=mismatch, encoder_noise=encoder_noise, dtype=dtype, progress=False)
                settings = dataclasses.replace(settings, threshold_scale=np.asarray(cal["threshold"] / cal["pool_gumbel_threshold"], np.float64))
                sim_steps += recalibrate_runs * n_steps
            sett = cast_floats(dataclasses.replace(settings, temperature=np.float64(temp)), dtype)
            faulty, free = minibatch(i)
            sim_steps += batch_size * n_steps
            (_, terms), grads = grad_fn(base_c, faulty, free, sett, n_steps, hold, block, log_params)
            lr_scale = 0.1 + 0.45 * (1.0 + np.cos(np.pi * frac))
            log_params, opt_state = opt_step(grads, opt_state, log_params, jnp.asarray(lr_scale, dtype))
            terms = jax.device_get(terms)
            rec = dict(iteration=i, seconds=time.perf_counter() - start, temperature=temp, learning_rate=float(learning_rate * lr_scale),
                       **{k: float(v) for k, v in terms.items() if k != "threshold"}, **{k: v.tolist() for k, v in current.items()},
                       threshold=np.asarray(terms["threshold"], np.float64).tolist(), threshold_scale=np.asarray(settings.threshold_scale).tolist(),
                       scenario_steps=sim_steps)
            history.append(rec)
            bar.update()
            bar.set_postfix(obj=f"{rec['objective']:.4g}", delay=f"{rec['delay_ms']:.1f}ms", h=f"{max(rec['threshold']):.3g}V", T=f"{temp:.3g}")
            if budget is not None and rec["seconds"] >= budget:
                break
    finally:
        bar.close()
    # the last iterate, unless it breaks the loop bound (the penalty is soft): then the
    # latest iterate that keeps it (at worst the start, when the start is inside it)
    feasible = lambda r: bool(np.all(loop_radii(base, r["k_r"], r["k_i"]) < np.asarray(settings.radius)))  # noqa: E731
    # (the last iterate's Gumbel thresholds were never computed: it takes the previous step's,
    # which the calibration replaces anyway)
    final = {k: np.asarray(v, np.float64) for k, v in (fixed | natural(jax.device_get(log_params))).items()} | {"threshold": np.asarray(history[-1]["threshold"])}
    if not feasible(final):
        final = next(({k: np.asarray(r[k]) for k in (*TRAINABLE, "threshold")} for r in reversed(history) if feasible(r)), final)
    params = with_gains(base, final["k_r"], final["k_i"], final["threshold"], final["effort_gain"])
    calibration = None
    if calibration_runs:
        calibration = calibrate_thresholds(params, false_alarm_rate=false_alarm_rate, n_runs=calibration_runs, n_steps=n_steps, seed=seed * 100003 + 99991,
                                           arm=arm, mismatch=mismatch, encoder_noise=encoder_noise, dtype=dtype, progress=progress)
        calibration["gumbel_threshold"] = np.asarray(final["threshold"], np.float64)
        params = with_gains(base, final["k_r"], final["k_i"], calibration["threshold"], final["effort_gain"])
    rho = np.asarray(spectral_radius(params.observer, params.dt))
    sim_steps += calibration_runs * n_steps
    return TuneResult(params=params, history=history, seconds=time.perf_counter() - start, spectral_radius=rho, calibration=calibration, scenario_steps=sim_steps)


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
    free = fault_free_runs(n_fault_free, seed=seed + 1, **kw)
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


def search(candidates, base: SimParams, scenarios: Scenario, *, n_steps: int = 3000, budget: float | None = None, radius=None, progress: bool = True, desc: str = "search", arm: Arm | None = None,
           max_evaluated: int | None = None) -> dict:
    """Evaluates ``candidates`` (an iterable of ``(k_r, k_i, threshold)`` or
    ``(k_r, k_i, threshold, effort_gain)``: without the 4th element ``base``'s adaptive-threshold
    gains stay) with the hard simulator on ``scenarios`` until the iterable, the wall-clock
    ``budget`` (s) or ``max_evaluated`` simulated candidates (a work budget: each costs
    ``B * n_steps`` scenario-steps; skipped ones cost none) runs out.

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
            history.append(dict(seconds=time.perf_counter() - start, score=score, k_r=np.broadcast_to(k_r, 3).tolist(), k_i=np.broadcast_to(k_i, 3).tolist(), threshold=np.broadcast_to(h, 3).tolist(),
                                effort_gain=np.asarray(p.detector.effort_gain, np.float64).tolist()))
            if score < best_score:
                best, best_score = p, score
            bar.update()
            bar.set_postfix(best=f"{best_score:.4g}ms")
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
    "calibrate_thresholds",
    "char_poly",
    "check_false_alarm_rate",
    "check_start",
    "controller_radius",
    "default_radius",
    "evaluation_batches",
    "from_log",
    "grid_candidates",
    "hard_score",
    "hard_statistics",
    "loop_radii",
    "make_settings",
    "min_calibration_runs",
    "n_feasible",
    "objective",
    "objective_terms",
    "per_joint_rate",
    "random_candidates",
    "schur_cohn",
    "search",
    "stability_margins",
    "stability_penalty",
    "surrogate_rollout",
    "tail_factor",
    "tail_threshold",
    "to_log",
    "tune",
    "window_peaks",
    "with_gains",
    "with_threshold",
]
