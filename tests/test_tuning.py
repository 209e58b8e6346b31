"""Gain tuning: the surrogate against the hard detector, its gradients against central
finite differences (float64), the Schur-Cohn stability test against eigenvalues, and the
``jaxfdi tune`` command (optimiser run, params file, bad input)."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxfdi
from jaxfdi import io, tuning
from jaxfdi.cli import main
from jaxfdi.sim.run import cast_floats

# explicit parameters (the defaults may be re-tuned): the first-guess observer, slower than the
# plant's PI loop on joint 1, a fixed threshold
PARAMS = jaxfdi.default_params(k_r=20.0, k_i=200.0, threshold=0.6, effort_gain=0.0)
N_STEPS = 500
HOLD = int(PARAMS.detector.hold)
# a point where every term is active: low thresholds (healthy peaks near h), joint 1 and 2
# loops slower than the plant's PI loop (speed penalty on), an adaptive threshold on
POINT = tuning.with_gains(PARAMS, (20.0, 30.0, 25.0), (200.0, 300.0, 250.0), (0.15, 0.2, 0.25), (0.05, 0.1, 0.08))


def short_batch(n=12, seed=3, faults=None):
    """Short moves, onsets early enough that every fault falls inside ``N_STEPS``."""
    sc = jaxfdi.sample_scenarios(n, seed=seed, faults=faults, duration_range=(0.25, 0.35), onset_range=(0.2, 0.5))
    return cast_floats(sc, jnp.float64)


BATCH = short_batch()  # all 8 fault matrices, fault-free included
FAULTY = short_batch(14, seed=5, faults=jaxfdi.all_fault_matrices(3)[1:])
FREE = short_batch(8, seed=6, faults=np.zeros((1, 3)))


def settings(temperature):
    return cast_floats(tuning.make_settings(PARAMS, temperature=temperature), jnp.float64)


_terms = jax.jit(tuning.objective_terms, static_argnums=(4, 5, 6))


def terms_of_log(log_params, base, sett, block=50):
    return _terms(tuning.from_log(base, log_params), FAULTY, FREE, sett, N_STEPS, HOLD, block)


# --- stability test -----------------------------------------------------------------------


@pytest.mark.parametrize("d", [2, 3, 4])
def test_char_poly_matches_numpy(d):
    m = np.random.default_rng(d).normal(size=(50, d, d))
    np.testing.assert_allclose(tuning.char_poly(jnp.asarray(m)), np.stack([np.poly(x) for x in m]), atol=1e-11)


@pytest.mark.parametrize("radius", [1.0, 0.9, 0.999])
def test_schur_cohn_agrees_with_eigenvalues(radius):
    rng = np.random.default_rng(7)
    m = rng.normal(size=(400, 3, 3)) * 0.55
    rho = np.abs(np.linalg.eigvals(m)).max(-1)
    c = np.asarray(tuning.char_poly(jnp.asarray(m)))
    k = np.asarray(tuning.schur_cohn(jnp.asarray(c / radius ** np.arange(4))))
    stable = np.all(1 - k**2 > 0, -1)
    assert 0.2 < stable.mean() < 0.8  # both kinds present
    np.testing.assert_array_equal(stable, rho < radius)


def test_stability_margins_of_observer_loops_match_spectral_radius():
    dt = PARAMS.dt
    for k_r, k_i in [(20, 200), (20, 100), (100, 600), (20, 420), (2000, 20000), (300, 3000)]:
        p = tuning.with_gains(PARAMS, k_r, k_i, 0.6)
        rho = np.asarray(jaxfdi.spectral_radius(p.observer, dt))
        for r in (0.999, 0.9943, 1.0):
            margins = np.asarray(tuning.stability_margins(p.observer, dt, r))
            np.testing.assert_array_equal(np.all(margins > 0, -1), rho < r, err_msg=f"{k_r}, {k_i}, r={r}")


def test_controller_radius_is_the_plant_pi_loop():
    # state (theta, omega, z) with v = 0: u = -kp theta + ki z, z+ = z - Ts theta
    a, b = np.asarray(PARAMS.observer.model.a), np.asarray(PARAMS.observer.model.b)
    kp, ki, dt = np.asarray(PARAMS.controller.kp), np.asarray(PARAMS.controller.ki), float(PARAMS.dt)
    expect = []
    for j in range(3):
        m = np.zeros((3, 3))
        m[:2, :2] = a[j] - np.outer(b[j], [kp[j], 0.0])
        m[:2, 2] = b[j] * ki[j]
        m[2] = [-dt, 0.0, 1.0]
        expect.append(np.abs(np.linalg.eigvals(m)).max())
    np.testing.assert_allclose(tuning.controller_radius(PARAMS), expect, rtol=1e-12)
    # this observer is slower than the plant loop on joint 1: the speed bound binds; the
    # defaults obey the paper's rule (faster than the plant) on every joint
    assert jaxfdi.spectral_radius(PARAMS.observer, PARAMS.dt)[0] > tuning.default_radius(PARAMS)[0]
    defaults = jaxfdi.default_params()
    assert np.all(np.asarray(jaxfdi.spectral_radius(defaults.observer, defaults.dt)) < tuning.default_radius(defaults))
    assert np.all(tuning.default_radius(PARAMS, rho_max=0.99) == 0.99)


# --- surrogate against the hard detector ----------------------------------------------------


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


@pytest.mark.parametrize("term", ["delay_ms", "threshold", "stability"])
def test_gradients_match_central_differences(term):
    # delay_ms depends on the gains directly and through the Gumbel thresholds h(K_R, K_I)
    sett = settings(0.05)
    base = cast_floats(POINT, jnp.float64)
    lp = tuning.to_log(base)
    grad = jax.jit(jax.grad(lambda lp: term_value(terms_of_log(lp, base, sett), term)))(lp)
    value = float(term_value(terms_of_log(lp, base, sett), term))
    assert value > 1e-6  # the term is active at this point
    eps = 1e-5
    nonzero = 0
    for k in tuning.TRAINABLE:
        for j in range(3):
            d = jnp.zeros(3).at[j].set(eps)
            fp = float(term_value(terms_of_log({**lp, k: lp[k] + d}, base, sett), term))
            fm = float(term_value(terms_of_log({**lp, k: lp[k] - d}, base, sett), term))
            fd = (fp - fm) / (2 * eps)
            g = float(grad[k][j])
            assert g == pytest.approx(fd, rel=1e-4, abs=1e-9 * max(abs(value), 1.0)), (term, k, j, g, fd)
            nonzero += abs(fd) > 1e-6 * abs(value)
    assert nonzero >= 3


def test_thresholds_are_the_gumbel_tail_of_the_fault_free_peaks():
    sett = settings(0.02)
    t = terms_of_log(tuning.to_log(cast_floats(POINT, jnp.float64)), cast_floats(POINT, jnp.float64), sett)
    run = jax.jit(jax.vmap(tuning.surrogate_rollout, in_axes=(None, 0, None, None, None, None)), static_argnums=(3, 4, 5))
    peaks = np.asarray(run(cast_floats(POINT, jnp.float64), FREE, 0.02, N_STEPS, HOLD, 50).peak)
    z = tuning.tail_factor(2.5e-4, 3)
    np.testing.assert_allclose(t["threshold"], peaks.mean(0) + z * peaks.std(0, ddof=1), rtol=1e-12)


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


def test_calibrated_thresholds_bound_the_hard_false_alarm_rate():
    p = tuning.with_gains(PARAMS, 60.0, 600.0, 0.6)
    kw = dict(n_steps=N_STEPS, mismatch=0.05, encoder_noise=2e-4)
    cal = tuning.calibrate_thresholds(p, false_alarm_rate=0.05, n_runs=3000, seed=11, **kw)
    h = cal["threshold"]
    assert np.all(cal["exceed"] <= tuning.per_joint_rate(0.05, 3) * 3000) and np.all(cal["exceed"] >= 1)
    q = tuning.with_gains(p, p.observer.k_r, p.observer.k_i, h)
    fault_free = lambda seed, n: tuning.fault_free_runs(n, seed=seed, mismatch=0.05, encoder_noise=2e-4)  # noqa: E731
    # the hard detector on the calibration runs themselves: exactly the runs over h
    m = jax.device_get(jaxfdi.simulate(fault_free(11, 3000), params=q, n_steps=N_STEPS))
    assert float(np.mean(m.false_alarm)) == pytest.approx(cal["false_alarm_rate_calibration"], abs=1.5 / 3000)
    # and on other runs the rate is the target: 200 expected in 4000, 4 sigma = 55
    m = jax.device_get(jaxfdi.simulate(fault_free(12, 4000), params=q, n_steps=N_STEPS))
    assert abs(int(np.sum(m.false_alarm)) - 200) < 55
    with pytest.raises(ValueError, match="n_runs must be at least"):
        tuning.calibrate_thresholds(p, false_alarm_rate=1e-4, n_runs=1000, **kw)


# --- hard statistics --------------------------------------------------------------------------


def test_hard_score_and_statistics_on_hand_made_metrics():
    nan, inf = np.nan, np.inf
    m = dict(
        faulty=np.array([True, True, True, True, False]),
        undetectable=np.array([False, False, True, False, False]),
        marginal=np.array([False, False, False, True, False]),
        excited=np.array([[1, 0, 0], [0, 1, 1], [0, 0, 0], [0, 0, 0], [0, 0, 0]], bool),  # runs 0, 1 detectable
        isolation_correct=np.array([True, False, False, True, False]),
        isolation_delay=np.array([0.05, nan, nan, 0.9, nan]),
        detected=np.array([True, True, False, True, False]),
        detection_delay=np.array([0.04, 0.03, nan, 0.9, nan]),
        false_alarm=np.array([False, False, False, False, False]),
        missed=np.array([False, False, False, False, False]),
    )
    ns = type("M", (), {})()
    vars(ns).update(m)
    # the second detectable run was not isolated: it costs the 3 s horizon; the undetectable
    # and the marginal runs (signature within the noise of h) are left out
    assert tuning.hard_score(ns, 3000, 1e-3) == pytest.approx((50.0 + 3000.0) / 2)
    free = type("M", (), {})()
    vars(free).update(false_alarm=np.array([False, True, False, False, False]))
    s = tuning.hard_statistics(ns, free)
    assert s["isolation_delay_mean_ms"] == pytest.approx(50.0) and s["detection_delay_mean_ms"] == pytest.approx(35.0)
    assert s["false_alarm_rate"] == 0.2 and s["false_alarms_fault_free"] == 1 and s["isolation_accuracy"] == 0.5
    assert s["undetectable"] == 1 and s["marginal"] == 1
    vars(ns)["false_alarm"] = np.array([False, False, False, False, True])
    assert tuning.hard_score(ns, 3000, 1e-3) == inf


# --- optimiser and command line -------------------------------------------------------------


def run_cli(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_tune_cli_writes_loadable_params_and_reduces_objective(tmp_path, capsys):
    out = tmp_path / "tuned.json"
    io.save_params(tmp_path / "start.json", PARAMS)
    code, text, err = run_cli(
        capsys,
        "tune",
        "--start",
        str(tmp_path / "start.json"),
        "--iterations",
        "8",
        "--batch-size",
        "8",
        "--steps",
        "300",
        "--learning-rate",
        "0.1",
        "--calibration-runs",
        "600",
        "--false-alarm-rate",
        "0.02",
        "--eval-scenarios",
        "8",
        "--no-progress",
        "--out",
        str(out),
    )
    assert code == 0, err
    assert "spectral radius" in text and "held-out check" in text and "calibrated on 600 fault-free runs" in text
    data = json.loads(out.read_text())
    hist = data["history"]
    assert len(hist) == 8 and hist[0]["iteration"] == 0
    # the start violates the speed bound (stability penalty ~ 1e4): the steps reach iterates
    # inside it, and the result is one of them
    assert min(r["objective"] for r in hist[4:]) < 0.2 * hist[0]["objective"]
    p = io.load_params(out)
    np.testing.assert_allclose(p.observer.k_r, data["params"]["observer"]["k_r"])
    assert np.all(np.asarray(p.observer.k_r) > 0) and np.all(np.asarray(p.detector.threshold) > 0)
    np.testing.assert_allclose(p.detector.threshold, data["calibration"]["threshold"])
    assert np.all(tuning.loop_radii(PARAMS, p.observer.k_r, p.observer.k_i) < tuning.default_radius(PARAMS))
    assert not np.allclose(p.observer.k_i, PARAMS.observer.k_i)
    assert not np.allclose(p.detector.effort_gain, PARAMS.detector.effort_gain)  # the adaptive gain is tuned too
    np.testing.assert_allclose(data["spectral_radius"], jaxfdi.spectral_radius(p.observer, p.dt), rtol=1e-6)
    code, text, err = run_cli(
        capsys, "demo", "--params", str(out), "--scenarios", "8", "--steps", "300", "--chunks", "1", "--no-plots", "--out", str(tmp_path / "demo")
    )
    assert code == 0, err


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--budget", "-5"], "--budget (s) must be a finite number > 0"),
        (["--iterations", "0"], "--iterations must be a positive integer"),
        (["--false-alarm-rate", "0.7"], "--false-alarm-rate = 0.7 is outside its allowed range (0, 0.5)"),
        (["--calibration-runs", "100"], "calibration_runs must be 0 or at least 11999"),
        (["--config", "CONFIG_UNKNOWN"], "unknown keys ['itrations']"),
        (["--config", "CONFIG_BADTYPE"], "'batch_size' must be an integer"),
        (["--start", "UNSTABLE"], "unstable"),
    ],
)
def test_tune_cli_bad_configuration(tmp_path, capsys, argv, message):
    (tmp_path / "unknown.json").write_text(json.dumps({"itrations": 3}))
    (tmp_path / "badtype.json").write_text(json.dumps({"batch_size": 2.5}))
    io.save_params(tmp_path / "unstable.json", tuning.with_gains(PARAMS, 5000.0, 1e5, 0.6))
    subst = {"CONFIG_UNKNOWN": tmp_path / "unknown.json", "CONFIG_BADTYPE": tmp_path / "badtype.json", "UNSTABLE": tmp_path / "unstable.json"}
    argv = [str(subst.get(a, a)) for a in argv]
    code, _, err = run_cli(capsys, "tune", *argv, "--no-progress", "--out", str(tmp_path / "x.json"))
    assert code == 2
    assert err.startswith("error: ") and message in err
    assert not (tmp_path / "x.json").exists()


def test_tune_api_rejects_bad_input():
    with pytest.raises(ValueError, match="budget"):
        tuning.tune(budget=-1.0)
    with pytest.raises(ValueError, match="unstable"):
        tuning.tune(tuning.with_gains(PARAMS, 20.0, 500.0, 0.6))  # K_I > K_R / tau on joint 1
    with pytest.raises(ValueError, match="temperature"):
        tuning.tune(temperature=(0.1, 0.0))
    with pytest.raises(ValueError, match="false_alarm_rate"):
        tuning.tune(false_alarm_rate=0.0)
    with pytest.raises(ValueError, match="batch_size must be at least 3"):
        tuning.tune(batch_size=2)
    with pytest.raises(ValueError, match="trainable"):
        tuning.tune(trainable=("k_r", "hold"))


def test_tune_moves_only_the_trainable_parameters():
    start = tuning.with_gains(PARAMS, (60.0, 60.0, 60.0), (600.0, 600.0, 600.0), 0.6, (0.0, 0.1, 0.2))
    res = tuning.tune(start, trainable=("k_r",), iterations=3, batch_size=8, n_steps=200, calibration_runs=0, learning_rate=0.2)
    p = res.params
    assert not np.allclose(p.observer.k_r, 60.0)
    np.testing.assert_array_equal(p.observer.k_i, start.observer.k_i)
    np.testing.assert_array_equal(p.detector.effort_gain, start.detector.effort_gain)  # 0 stays 0 (not the logit floor)
    assert all(r["effort_gain"] == [0.0, 0.1, 0.2] for r in res.history)


def test_loop_radii_and_search_respect_the_bound():
    k_r = np.array([[20.0, 20.0, 20.0], [100.0, 300.0, 2000.0]])
    k_i = np.array([[200.0, 100.0, 420.0], [600.0, 3000.0, 20000.0]])
    for kr, ki, rho in zip(k_r, k_i, tuning.loop_radii(PARAMS, k_r, k_i)):
        np.testing.assert_allclose(rho, jaxfdi.spectral_radius(tuning.with_gains(PARAMS, kr, ki, 0.6).observer, PARAMS.dt), rtol=1e-10)
    # the default gains break the faster-than-plant bound on joint 1: skipped, nothing simulated
    out = tuning.search([(20.0, 200.0, 0.6)], PARAMS, BATCH, n_steps=N_STEPS)
    assert out["evaluated"] == 0 and out["skipped"] == 1 and out["params"] is None
    cands = tuning.grid_candidates(4)
    assert len(cands) == 64 and 0 < tuning.n_feasible(cands, PARAMS) < 64


def test_format_1_params_files_load_as_a_fixed_threshold(tmp_path):
    io.save_params(tmp_path / "p.json", PARAMS)
    data = json.loads((tmp_path / "p.json").read_text())
    det = data["params"]["detector"]
    del det["effort_gain"], det["effort_pole"]
    det["excite_tol"] = 0.02  # format 1 had it; it is dropped
    data["format"] = "jaxfdi-params-1"
    (tmp_path / "old.json").write_text(json.dumps(data))
    p = io.load_params(tmp_path / "old.json")
    np.testing.assert_array_equal(p.detector.effort_gain, [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(p.detector.threshold, PARAMS.detector.threshold)
