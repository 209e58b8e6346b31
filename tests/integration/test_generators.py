"""The residual generators inside the simulator's scan (``jaxfdi.residuals``), float64:
each generator's recorded residual against its standalone update (or a plain-numpy
reimplementation) driven by the recorded readings and commands; the parity relation's
exactness; the generators on both plants with the supervisor; the settings' checks."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxfdi
from jaxfdi.core.plant import split
from jaxfdi.dynamics import rigid_arm
from jaxfdi.residuals import (
    default_generator,
    imm_init,
    imm_update,
    kalman_init,
    kalman_update,
    momentum_init,
    momentum_update,
    servo_momentum_init,
    servo_momentum_update,
)
from jaxfdi.residuals.momentum import voltage_gain

GENERATORS = ("observer", "momentum", "kalman", "imm", "parity")  # the generators of the servo model

STEPS = 1200
DT = 1e-3


def scenarios(plant=None, noise=2e-4):
    """Three runs: healthy, joint 2 blocked at 0.5 s, joints 1 and 3 blocked at 0.6 s."""
    kw = {} if plant is None else dict(plant=plant)
    return jaxfdi.make_scenarios(
        [[0.3, 0.9, 0.5]] * 3,
        [[1.1, 0.4, 1.2]] * 3,
        move_duration=0.9,
        fault=[[0, 0, 0], [0, 1, 0], [1, 0, 1]],
        onset=[np.inf, 0.5, 0.6],
        tau=np.array(jaxfdi.core.plant.DEFAULT_TAU) * 1.04,
        gain=np.array(jaxfdi.core.plant.DEFAULT_GAIN) * 0.97,
        encoder_noise=noise,
        seed=[1, 2, 3],
        **kw,
    )


def record(params, sc):
    m, traj = jaxfdi.simulate(sc, params=params, n_steps=STEPS, record=True, dtype=jnp.float64)
    return m, np.asarray(traj.measured), np.asarray(traj.u), np.asarray(traj.x_c1)


def replay(step, state, y, u, theta0):
    """Runs ``step(state, (y_n, y_{n-1}, u_n, u_{n-1})) -> (state, residual_n)`` over a recorded
    run (at rest at ``theta0`` before it): the residuals (N, J)."""
    y_prev = np.concatenate([theta0[None], y[:-1]])
    u_prev = np.concatenate([np.zeros_like(u[:1]), u[:-1]])
    return np.asarray(jax.jit(lambda s0, xs: jax.lax.scan(step, s0, xs)[1])(state, (y, y_prev, u, u_prev)))


@pytest.mark.parametrize("name", ["kalman", "imm", "momentum", "parity"])
def test_recorded_residual_is_the_standalone_generator_on_the_recorded_signals(name):
    params = jaxfdi.default_params(generator=name)
    sc = scenarios()
    m, y, u, residual = record(params, sc)
    settings = jax.tree_util.tree_map(jnp.asarray, params.generator)
    coeffs = split(jax.tree_util.tree_map(jnp.asarray, params.observer.model))
    tau, gain = np.array(jaxfdi.core.plant.DEFAULT_TAU), np.array(jaxfdi.core.plant.DEFAULT_GAIN)

    def kalman(s, x):
        s, _, stat = kalman_update(settings, coeffs, s, x[0], x[3])  # u_{n-1} held over the sample
        return s, stat

    def imm(s, x):
        s, _, log_odds = imm_update(settings, coeffs, s, x[0], x[3])
        return s, jax.nn.softplus(log_odds)  # -log P(healthy)

    def momentum(s, x):
        return servo_momentum_update(tau, gain, settings, s, (x[0] - x[1]) / DT, x[2], DT)  # the encoder difference

    for b in range(3):
        theta0 = np.asarray(sc.theta_start)[b]
        if name == "kalman":
            got = replay(kalman, kalman_init(settings, jnp.asarray(theta0)), y[b], u[b], theta0)
        elif name == "imm":
            got = replay(imm, imm_init(settings, jnp.asarray(theta0)), y[b], u[b], theta0)
        elif name == "momentum":
            got = replay(momentum, servo_momentum_init(tau, gain, settings, np.zeros(3)), y[b], u[b], theta0)
        else:
            got = numpy_parity(params, theta0, y[b], u[b])
        np.testing.assert_allclose(residual[b], got, rtol=1e-9, atol=1e-10 * np.abs(got).max())
    # the blocked joints are found, the healthy run raises nothing
    assert not m.false_alarm[0] and m.isolation_correct[1] and m.isolation_correct[2]


def numpy_parity(params, theta0, y, u):
    """The parity relation of the servo model, written from the model matrices in numpy: the
    left null vector ``w`` of the three-sample observability matrix, ``w (Y - T U)``, divided
    by ``w T 1`` (an input offset's effect), averaged with the forgetting factor."""
    a, b = np.asarray(params.observer.model.a), np.asarray(params.observer.model.b)
    forget = float(params.generator.forget)
    out = np.empty_like(y)
    for j in range(y.shape[1]):
        c = np.array([1.0, 0.0])
        obs = np.stack([c, c @ a[j], c @ a[j] @ a[j]])  # rows y_{n-2}, y_{n-1}, y_n
        w = np.linalg.svd(obs.T)[2][-1]  # w obs = 0
        # Toeplitz of the Markov parameters: y_{n-1} gets c b u_{n-2}, y_n gets c a b u_{n-2} + c b u_{n-1}
        toeplitz = np.array([[0.0, 0.0], [c @ b[j], 0.0], [c @ a[j] @ b[j], c @ b[j]]])
        gain = w @ toeplitz @ np.ones(2)
        ys = np.concatenate([[theta0[j]] * 2, y[:, j]])
        us = np.concatenate([[0.0, 0.0], u[:, j]])
        e = 0.0
        for n in range(len(y)):
            r = w @ (ys[n : n + 3] - toeplitz @ us[n : n + 2])
            e = forget * e + (1 - forget) * r / gain
            out[n, j] = e
    return out


def test_parity_is_exact_on_the_nominal_model_and_reads_minus_u_on_a_blocked_joint():
    params = jaxfdi.default_params(generator="parity")
    sc = jaxfdi.make_scenarios([0.3, 0.9, 0.5], [1.1, 0.4, 1.2], move_duration=0.9, fault=[0, 1, 0], onset=0.5)  # the nominal plant
    m, traj = jaxfdi.simulate(sc, params=params, n_steps=STEPS, record=True, dtype=jnp.float64)
    r, u = np.asarray(traj.x_c1), np.asarray(traj.u)
    assert np.abs(r[:500]).max() < 1e-9  # healthy, exact model, no noise: the relation holds
    # blocked: e -> the window's average of -u (the input lost); u is smooth over the window
    forget = float(params.generator.forget)
    expected = np.zeros(STEPS)
    for n in range(501, STEPS):
        expected[n] = forget * expected[n - 1] + (1 - forget) * (-u[n - 1, 1])
    np.testing.assert_allclose(r[700:, 1], expected[700:], atol=0.02 * np.abs(u[700:, 1]).max() + 1e-3)
    assert np.abs(r[:, [0, 2]]).max() < 1e-9 and m.isolation_correct


def test_momentum_on_the_rigid_model_is_the_standalone_observer():
    params = jaxfdi.default_params(generator="momentum", model="rigid")
    sc = scenarios(plant=rigid_arm(), noise=0.0)
    m, y, u, residual = record(params, sc)
    rigid = jax.tree_util.tree_map(jnp.asarray, params.observer.model)
    settings = jax.tree_util.tree_map(jnp.asarray, params.generator)
    k_u = np.asarray(voltage_gain(rigid, jnp.float64))

    def step(s, x):
        s, r = momentum_update(rigid, settings, s, x[0], (x[0] - x[1]) / DT, x[2], DT)
        return s, r / k_u

    for b in (0, 1):
        theta0 = np.asarray(sc.theta_start)[b]
        got = replay(step, momentum_init(rigid, settings, jnp.asarray(theta0), jnp.zeros(3)), y[b], u[b], theta0)
        np.testing.assert_allclose(residual[b], got, rtol=1e-9, atol=1e-10 * np.abs(got).max())
    # the braked joint: its residual follows -u (the motor's torque taken by the brake, in volts)
    late = slice(1000, STEPS)
    np.testing.assert_allclose(residual[1, late, 1], -u[1, late, 1], atol=0.1 * np.abs(u[1, late, 1]).max() + 0.05)


@pytest.mark.parametrize("name", GENERATORS)
def test_every_generator_with_the_supervisor_on_both_plants(name):
    # one compiled program per generator and plant. Servos: the blocked joints are isolated at
    # the shipped thresholds, their angles estimated and the supervisor re-plans with the
    # healthy joints. Coupled arm (gravity and coupling are mismatch to the servo model): at
    # thresholds calibrated there, the blocks are detected, the healthy run raises nothing.
    # float32, the users' default: the tuning test below runs the same servo program
    sc = scenarios()
    m = jaxfdi.simulate(sc, params=jaxfdi.default_params(generator=name), n_steps=STEPS, supervisor=True)
    assert bool(m.isolation_correct[1]) and bool(m.isolation_correct[2]) and not bool(m.false_alarm[0])
    np.testing.assert_allclose(m.theta0_hat[1, 1], m.theta0_true[1, 1], atol=0.01)
    assert bool(m.replanned[1]) and bool(m.replanned[2])
    params = jaxfdi.default_params(generator=name, model="rigid" if name in ("observer", "momentum") else "servo")
    # 2 % false alarms per run on 256 runs (at 10 % on 48, a pre-onset alarm was a matter of float32 rounding between layouts)
    cal = jaxfdi.tuning.calibrate_thresholds(params, plant="rigid", n_runs=256, false_alarm_rate=0.02, n_steps=900)
    params = jaxfdi.sim.params.with_values(params, threshold=cal["threshold"])
    m = jaxfdi.simulate(scenarios(plant=rigid_arm()), params=params, n_steps=900, supervisor=True)
    assert not bool(m.false_alarm[0]) and not bool(m.replanned[0])
    if name == "imm":  # its log-odds saturate below thresholds calibrated there (README: 0 % isolated)
        assert not np.any(np.asarray(m.alarm_time)[1:] < 0.5)
        return
    assert bool(m.detected[1]) and bool(m.detected[2]), (m.alarm_time, cal["threshold"])
    assert bool(m.replanned[1]) and bool(m.replanned[2])


def test_k_hat_where_the_residual_estimates_an_input_offset():
    # eq. 9's least squares -sum(r u) / sum(u^2) over the driven samples after onset, from the
    # recorded residual; the lagging residuals (momentum 1 / k_o = 50 ms, parity 100 samples)
    # read low, the observer's within 5 % of k = 1
    sc = jaxfdi.make_scenarios([0.3, 0.9, 0.5], [1.1, 0.4, 1.2], move_duration=0.9, fault=[0, 1, 0], onset=0.5)
    for name in GENERATORS:
        params = jaxfdi.default_params(generator=name)
        m, traj = jaxfdi.simulate(sc, params=params, n_steps=STEPS, dtype=jnp.float64, record=True)
        r, u = np.asarray(traj.x_c1)[:, 1], np.asarray(traj.u)[:, 1]
        driven = (np.asarray(traj.t) >= 0.5) & (np.abs(u) >= float(params.detector.drive_level))
        if name in ("kalman", "imm"):
            assert np.isnan(float(m.k_hat[1]))
            continue
        np.testing.assert_allclose(m.k_hat[1], -np.sum(r[driven] * u[driven]) / np.sum(u[driven] ** 2), rtol=1e-10)
        assert 0.8 < float(m.k_hat[1]) < 1.05, name
        if name == "observer":
            assert abs(float(m.k_hat[1]) - 1.0) < 0.05


def test_bad_generator_settings_are_refused_before_tracing():
    with pytest.raises(ValueError, match="unknown residual generator 'luenberger'"):
        jaxfdi.default_params(generator="luenberger")
    kalman = default_generator("kalman", 3)
    for field, value, match in (
        ("r", np.array([4e-8, 0.0, 4e-8]), "KalmanSettings.r"),
        ("q_omega", np.array([1e-5, -1.0, 1e-5]), "KalmanSettings.q_omega"),
        ("forget", np.float64(1.0), "forget"),
    ):
        with pytest.raises(ValueError, match=match):
            jaxfdi.default_params(generator=dataclasses.replace(kalman, **{field: value}))
    imm = default_generator("imm", 3)
    with pytest.raises(ValueError, match="q_omega_blocked"):
        jaxfdi.default_params(generator=dataclasses.replace(imm, q_omega_blocked=np.zeros(3)))
    with pytest.raises(ValueError, match="p_switch"):
        jaxfdi.default_params(generator=dataclasses.replace(imm, p_switch=np.float64(0.0)))
    with pytest.raises(ValueError, match="k_o \\* dt"):  # the residual's pole 1 - k_o dt outside the unit circle
        jaxfdi.default_params(generator=jaxfdi.residuals.MomentumSettings(k_o=np.full(3, 2500.0)))
    with pytest.raises(ValueError, match="shape \\(3,\\)"):
        jaxfdi.default_params(generator=jaxfdi.residuals.MomentumSettings(k_o=np.full(2, 20.0)))
    with pytest.raises(ValueError, match="servo model of order 2"):
        jaxfdi.default_params(generator="kalman", model="rigid")
    with pytest.raises(ValueError, match="every encoder"):
        jaxfdi.default_params(generator="parity", outputs=["theta1", "theta3", "gripper"])
    with pytest.raises(ValueError, match="params.generator must be a registered residual generator"):
        jaxfdi.simulate(scenarios(), params=dataclasses.replace(jaxfdi.default_params(), generator=object()), n_steps=10)


def short_batch(n, seed, faults):
    sc = jaxfdi.sample_scenarios(n, seed=seed, faults=faults, duration_range=(0.25, 0.35), onset_range=(0.2, 0.4))
    return jaxfdi.sim.run.cast_floats(sc, jnp.float64)


@pytest.mark.parametrize("name", ["momentum", "kalman", "imm", "parity"])
def test_gradient_of_the_tuning_objective_matches_central_differences(name):
    # the chance-constrained objective (expected isolation delay at Gumbel thresholds of the
    # fault-free peaks) through each generator's parameters, in their unconstrained form
    from jaxfdi import tuning

    base = jaxfdi.sim.run.cast_floats(jaxfdi.default_params(generator=name), jnp.float64)
    faulty = short_batch(6, 5, jaxfdi.all_fault_matrices(3)[1:])
    free = short_batch(4, 6, np.zeros((1, 3)))
    sett = jaxfdi.sim.run.cast_floats(tuning.make_settings(base, temperature=0.05 * tuning.residual_scale(base)), jnp.float64)
    fn = jax.jit(lambda lp: tuning.objective(lp, base, faulty, free, sett, 400, int(base.detector.hold), 50)[0])
    lp = tuning.to_log(base)
    assert set(lp) == set(tuning.trainable_of(name))
    grad = jax.jit(jax.grad(fn))(lp)
    value = float(fn(lp))
    assert value > 0.1  # a delay in ms
    # a component far below the gradient's largest one is compared at 1e-4 of that one: the
    # peaks and window minima are maxima over samples, whose kinks a difference step may cross
    scale = max(float(np.max(np.abs(g))) for g in grad.values())
    eps, nonzero = 1e-5, 0
    for k, v in lp.items():
        for j in range(np.size(v)):
            d = jnp.zeros(np.shape(v)).at[(j,) if np.ndim(v) else ()].set(eps)
            fd = (float(fn({**lp, k: v + d})) - float(fn({**lp, k: v - d}))) / (2 * eps)
            g = float(np.ravel(grad[k])[j])
            assert g == pytest.approx(fd, rel=1e-4, abs=1e-4 * scale), (k, j, g, fd, scale)
            nonzero += abs(fd) > 1e-2 * scale
    assert nonzero >= 2


@pytest.mark.parametrize("name", ["kalman", "parity"])
def test_tune_runs_on_a_generator_and_its_result_runs_with_the_supervisor(tmp_path, name):
    # the same tuner on another generator's parameters, its params file, the supervisor
    result = jaxfdi.tuning.tune(
        jaxfdi.default_params(generator=name), iterations=3, batch_size=24, n_steps=500, calibration_runs=0, recalibrate_every=0, dtype=jnp.float32
    )
    assert [r["iteration"] for r in result.history] == [0, 1, 2]
    assert all(np.isfinite(r["objective"]) for r in result.history)
    start = jaxfdi.tuning.current_values(jaxfdi.default_params(generator=name))
    moved = jaxfdi.tuning.current_values(result.params)
    assert set(moved) == set(start) and any(not np.allclose(moved[k], start[k]) for k in start)
    back = jaxfdi.io.load_params(jaxfdi.io.save_params(tmp_path / "tuned.json", result.params))
    m = jaxfdi.simulate(scenarios(), params=back, n_steps=STEPS, supervisor=True)
    assert m.detected[1] and m.detected[2]
    with pytest.raises(ValueError, match="trainable must be a non-empty subset of \\('forget'"):
        jaxfdi.tuning.tune(jaxfdi.default_params(generator="parity"), trainable=("k_r",), iterations=1)


def test_sweep_over_generators_equals_direct_simulation(tmp_path):
    # sweep.generator at its defaults, and a params file of another generator (its thresholds
    # swept): each cell's runs are the simulator's on the same scenarios
    from jaxfdi import sweep as sw

    text = """
[sweep]
name = "gen"
seed = 3
samples = 6
steps = 700
chunk_size = 12
generator = "imm"

[scenario]
fault = [[0, 1, 0], [1, 0, 1]]
duration = 0.4
move_start = 0.05
onset = 0.2
"""
    (tmp_path / "imm.toml").write_text(text)
    spec = sw.load_sweep(tmp_path / "imm.toml")
    scen, params, _ = sw.chunk_scenarios(spec, 0)
    assert isinstance(params.generator, jaxfdi.residuals.ImmSettings)
    sw.run_sweep(spec, tmp_path / "out")
    sw.merge(spec, tmp_path / "out")
    with np.load(tmp_path / "out" / "results.npz") as z:
        got = {k: z[k] for k in ("detected", "detection_delay", "isolation_correct")}
    m = jaxfdi.simulate(scen, params=params, n_steps=spec.steps)
    np.testing.assert_array_equal(got["detected"][:12], np.asarray(m.detected))
    np.testing.assert_array_equal(got["isolation_correct"][:12], np.asarray(m.isolation_correct))
    np.testing.assert_allclose(got["detection_delay"][:12], np.asarray(m.detection_delay), rtol=1e-6)
    assert got["detected"].mean() > 0.5
    jaxfdi.io.save_params(tmp_path / "parity.json", jaxfdi.default_params(generator="parity"))
    (tmp_path / "p.toml").write_text(text.replace('generator = "imm"', 'params_file = "parity.json"') + "\n[params]\nthreshold = {values = [0.2, 0.4]}\n")
    spec = sw.load_sweep(tmp_path / "p.toml")
    _, params, _ = sw.chunk_scenarios(spec, 1)
    assert isinstance(params.generator, jaxfdi.residuals.ParitySettings)
    with pytest.raises(ValueError, match="sweep.generator: unknown residual generator"):
        (tmp_path / "bad.toml").write_text(text.replace('"imm"', '"luenberger"'))
        sw.load_sweep(tmp_path / "bad.toml")
