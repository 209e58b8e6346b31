"""``jaxfdi.tuning.surrogate``: the surrogate against the hard detector, its gradients against central
finite differences (float64), and the Gumbel thresholds of the fault-free peaks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxfdi
from jaxfdi import tuning
from jaxfdi.sim.run import cast_floats
from tuning.cases import BATCH, FAULTY, FREE, HOLD, N_STEPS, PARAMS, POINT


def settings(temperature):
    return cast_floats(tuning.make_settings(PARAMS, temperature=temperature), jnp.float64)


_terms = jax.jit(tuning.objective_terms, static_argnums=(4, 5, 6, 7, 8))


def terms_of_log(log_params, base, sett, block=50, rule="gumbel", free=FREE, features=tuning.GRADIENT):
    return _terms(tuning.from_log(base, log_params), FAULTY, free, sett, N_STEPS, HOLD, block, rule, features)


def test_cold_surrogate_is_the_hard_alarm_delay_and_false_alarm():
    p = cast_floats(tuning.with_gains(PARAMS, 20.0, 200.0, (0.3, 0.25, 0.2)), jnp.float64)
    run = jax.jit(jax.vmap(tuning.surrogate_rollout, in_axes=(None, 0, None, None, None, None)), static_argnums=(3, 4, 5))
    terms = jax.device_get(run(p, BATCH, 1e-6, N_STEPS, HOLD, 50))
    m = jax.device_get(jaxfdi.simulate(BATCH, params=p, n_steps=N_STEPS, dtype=jnp.float64))
    onset_step = np.ceil(np.asarray(BATCH.onset) / float(PARAMS.dt) - 1e-9).astype(int)
    alarm_step = np.where(np.isfinite(m.alarm_time), np.round(m.alarm_time / float(PARAMS.dt)), N_STEPS).astype(int)
    faulty = np.asarray(BATCH.fault) > 0
    # the run's delay is its last faulty joint's: the hard isolation delay
    checked, multi, hard = 0, 0, 0
    for b in np.nonzero(terms.run_mask)[0]:
        steps = alarm_step[b][faulty[b]]
        if np.all(steps >= onset_step[b]) and np.all(steps < N_STEPS):
            assert terms.run_delay[b] == pytest.approx(steps.max() - onset_step[b], abs=1e-6)
            checked += 1
            multi += steps.size > 1
            if m.isolation_correct[b]:  # (else a healthy joint alarmed too: no hard isolation delay)
                assert m.isolation_delay[b] == pytest.approx((steps.max() - onset_step[b]) * float(PARAMS.dt), abs=1.01 * float(PARAMS.dt))
                hard += 1
    np.testing.assert_array_equal(terms.run_mask, m.faulty & np.all(m.excited | ~faulty, -1))
    assert checked >= 5 and multi >= 2 and hard >= 3, (checked, multi, hard)
    # healthy joints: peak of the window minimum above h <=> the hard alarm went off
    h = np.asarray(p.detector.threshold)
    healthy = ~faulty
    np.testing.assert_array_equal((terms.peak > h)[healthy], m.alarm[healthy])
    assert m.alarm[healthy].any() and not m.alarm[healthy].all()


def test_checkpoint_block_length_changes_nothing():
    sett = settings(0.05)
    lp = tuning.to_log(cast_floats(POINT, jnp.float64))
    base = cast_floats(POINT, jnp.float64)
    vg = jax.jit(jax.value_and_grad(lambda lp, blk: tuning.objective(lp, base, FAULTY, FREE, sett, N_STEPS, HOLD, blk), has_aux=True), static_argnums=1)
    (v_ref, _), g_ref = vg(lp, 50)
    for blk in (7, N_STEPS):
        (v, _), g = vg(lp, blk)
        assert float(v) == pytest.approx(float(v_ref), rel=1e-12)
        for k in g:
            np.testing.assert_allclose(g[k], g_ref[k], rtol=1e-9)


def term_value(terms, term):
    return jnp.sum(terms["threshold"]) if term == "threshold" else terms[term]


@pytest.mark.parametrize("term, rule", [("delay_ms", "gumbel"), ("threshold", "gumbel"), ("stability", "gumbel"), ("delay_ms", "max")])
def test_gradients_match_central_differences(term, rule):
    # delay_ms depends on the gains directly and through the thresholds h(K_R, K_I) (Gumbel, or
    # each joint's largest fault-free peak: its argmax run does not change within eps here)
    sett = settings(0.05)
    base = cast_floats(POINT, jnp.float64)
    lp = tuning.to_log(base)
    grad = jax.jit(jax.grad(lambda lp: term_value(terms_of_log(lp, base, sett, rule=rule), term)))(lp)
    value = float(term_value(terms_of_log(lp, base, sett, rule=rule), term))
    assert value > 1e-6  # the term is active at this point
    eps = 1e-5
    nonzero = 0
    for k in tuning.TRAINABLE:
        for j in range(3):
            d = jnp.zeros(3).at[j].set(eps)
            fp = float(term_value(terms_of_log({**lp, k: lp[k] + d}, base, sett, rule=rule), term))
            fm = float(term_value(terms_of_log({**lp, k: lp[k] - d}, base, sett, rule=rule), term))
            fd = (fp - fm) / (2 * eps)
            g = float(grad[k][j])
            assert g == pytest.approx(fd, rel=1e-4, abs=1e-9 * max(abs(value), 1.0)), (term, k, j, g, fd)
            nonzero += abs(fd) > 1e-6 * abs(value)
    assert nonzero >= 3


def test_the_series_terms_are_the_streamed_rollout():
    # the objective keeps each run's window minima and sums them once the thresholds are known;
    # the calibration streams the same sums: the same terms (float64 rounding)
    p = cast_floats(POINT, jnp.float64)
    run = jax.jit(jax.vmap(tuning.surrogate_rollout, in_axes=(None, 0, None, None, None, None)), static_argnums=(3, 4, 5))
    streamed = jax.device_get(run(p, BATCH, 0.05, N_STEPS, HOLD, 50))
    series = jax.jit(tuning.batched_series, static_argnums=(2, 3, 4))(p, BATCH, N_STEPS, HOLD, 50)
    assert series.w.shape == (12, N_STEPS, 3)
    terms = jax.device_get(tuning.series_terms(p, BATCH.fault, series, p.detector.threshold, 0.05, N_STEPS))
    np.testing.assert_array_equal(terms.run_mask, streamed.run_mask)
    assert terms.run_mask.sum() >= 5
    np.testing.assert_allclose(terms.run_delay, streamed.run_delay, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(terms.peak, streamed.peak, rtol=1e-12)


def test_one_scan_over_both_batches_is_two_scans(monkeypatch):
    # batches that cannot be joined (other fields) run in two scans: the same value and gradient
    sett = settings(0.05)
    base = cast_floats(POINT, jnp.float64)
    lp = tuning.to_log(base)

    def value_and_grad():
        f = jax.jit(jax.value_and_grad(lambda lp: tuning.objective(lp, base, FAULTY, FREE, sett, N_STEPS, HOLD, 50)[0]))
        return jax.device_get(f(lp))

    assert tuning.surrogate.joinable(FREE, FAULTY)
    v_one, g_one = value_and_grad()
    monkeypatch.setattr(tuning.surrogate, "joinable", lambda a, b: False)
    v_two, g_two = value_and_grad()
    assert float(v_one) == pytest.approx(float(v_two), rel=1e-12) and float(v_one) > 1.0
    for k in g_one:
        np.testing.assert_allclose(g_one[k], g_two[k], rtol=1e-10, atol=1e-14)


def test_thresholds_are_the_gumbel_tail_of_the_fault_free_peaks():
    sett = settings(0.02)
    t = terms_of_log(tuning.to_log(cast_floats(POINT, jnp.float64)), cast_floats(POINT, jnp.float64), sett)
    run = jax.jit(jax.vmap(tuning.surrogate_rollout, in_axes=(None, 0, None, None, None, None)), static_argnums=(3, 4, 5))
    peaks = np.asarray(run(cast_floats(POINT, jnp.float64), FREE, 0.02, N_STEPS, HOLD, 50).peak)
    z = tuning.tail_factor(2.5e-4, 3)
    np.testing.assert_allclose(t["threshold"], peaks.mean(0) + z * peaks.std(0, ddof=1), rtol=1e-12)


def test_max_rule_on_the_tail_runs_is_the_pool_max_in_value_and_gradient():
    # the thresholds are each joint's largest peak; the runs tail_runs picks from a forward pass
    # carry the whole pool's value and gradient, and the simulator's layout the same value
    sett = settings(0.05)
    base = cast_floats(POINT, jnp.float64)
    lp = tuning.to_log(base)
    peaks = np.asarray(tuning.window_peaks(base, FREE, N_STEPS))
    idx = tuning.tail_runs(peaks, 2)
    assert idx.shape == (6,) and set(np.argmax(peaks, 0)) <= set(idx)
    sub = jax.tree_util.tree_map(lambda a: a[idx] if np.ndim(a) and np.shape(a)[0] == np.shape(FREE.theta_start)[0] else a, FREE)
    full = terms_of_log(lp, base, sett, rule="max")
    np.testing.assert_allclose(full["threshold"], peaks.max(0), rtol=1e-9)
    part = terms_of_log(lp, base, sett, rule="max", free=sub)
    fwd = terms_of_log(lp, base, sett, rule="max", features=tuning.FORWARD)
    for k in ("threshold", "delay_ms"):
        np.testing.assert_allclose(part[k], full[k], rtol=1e-12)
        np.testing.assert_allclose(fwd[k], full[k], rtol=1e-9)
    grad = jax.jit(jax.grad(lambda lp, free: terms_of_log(lp, base, sett, rule="max", free=free)["delay_ms"]))
    g_full, g_part = grad(lp, FREE), grad(lp, sub)
    for k in g_full:
        np.testing.assert_allclose(g_part[k], g_full[k], rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="threshold rule must be one of gumbel, max"):
        tuning.check_rule("median")


@pytest.mark.parametrize("alpha", [1e-3, 2.5e-4, 0.05])
def test_tail_factor_is_the_gumbel_quantile(alpha):
    # the per-joint rates compose to alpha over 3 independent joints
    a_j = tuning.per_joint_rate(alpha, 3)
    assert 1 - (1 - a_j) ** 3 == pytest.approx(alpha, rel=1e-12)
    # mean + z std of Gumbel(mu, beta) samples is the exact 1 - a_j quantile
    mu, beta = 0.1, 0.02
    x = np.random.default_rng(0).gumbel(mu, beta, size=(400_000, 1))
    exact = mu - beta * np.log(-np.log1p(-a_j))
    assert float(tuning.tail_threshold(jnp.asarray(x), tuning.tail_factor(alpha, 3))[0]) == pytest.approx(exact, rel=2e-3)
