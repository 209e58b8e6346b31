"""The coupled rigid-body arm as the simulator's plant and as the observer's model (float64)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxfdi
from jaxfdi.dynamics import rigid_arm, rigid_step, with_payload

STEPS = 1500


def record(sc, params, **kw):
    return jaxfdi.simulate(sc, params=params, n_steps=STEPS, record=True, dtype=jnp.float64, **kw)


def one_scenario(**kw):
    base = dict(move_duration=1.0, plant=rigid_arm(), encoder_noise=0.0)
    return jaxfdi.make_scenarios([0.3, 0.9, 0.5], [1.1, 0.4, 1.2], **(base | kw))


def test_simulated_plant_is_the_rigid_step_with_the_brake_at_onset():
    # replay the recorded commands through dynamics.rigid_step: the simulator applies exactly that
    # plant, with joint 2 braked from the first sample at or after the onset
    sc = one_scenario(fault=[0.0, 1.0, 0.0], onset=0.5)
    m, traj = record(sc, jaxfdi.default_params())
    theta, u = np.asarray(traj.theta), np.asarray(traj.u)
    onset = int(np.ceil(0.5 / 1e-3))
    plant = jax.tree_util.tree_map(jnp.asarray, sc.plant)

    def replay(carry, inputs):
        x, omega = rigid_step(plant, carry[0], carry[1], inputs[0], 1e-3, locked=inputs[1])
        return (x, omega), x

    locked = np.zeros((STEPS - 1, 3), bool)
    locked[onset:, 1] = True
    _, replayed = jax.lax.scan(replay, (jnp.asarray(theta[0]), jnp.zeros(3)), (jnp.asarray(u[:-1]), jnp.asarray(locked)))
    np.testing.assert_allclose(np.asarray(replayed), theta[1:], rtol=0, atol=1e-12)
    # the blocked joint holds its angle to the last bit while the others keep moving
    assert np.all(theta[onset:, 1] == theta[onset, 1])
    assert np.ptp(theta[onset:, 0]) > 0.1 and np.ptp(theta[onset:, 2]) > 0.1
    assert float(m.theta0_true[1]) == theta[onset, 1]


def test_observer_with_the_exact_rigid_model_has_no_residual_when_healthy():
    # option (b): the FDI model integrates the same rigid dynamics; without fault, noise or
    # mismatch the model follows the arm exactly and x_c1 stays at rounding level
    sc = one_scenario()
    params = jaxfdi.default_params(model=sc.plant)
    m, traj = record(sc, params)
    assert np.max(np.abs(np.asarray(traj.x_c1))) < 1e-9
    assert not bool(m.false_alarm)


def test_servo_model_sees_gravity_and_coupling_as_mismatch():
    # option (a): the decoupled nominal servos. In a vertical plane the PI integral carries the
    # gravity load, which the servo model does not have: x_c1 shows it; on a table it is smaller
    vertical = one_scenario()
    table = one_scenario(plant=rigid_arm(gravity=0.0, coulomb=0.0))
    params = jaxfdi.default_params()
    peak = [np.max(np.abs(np.asarray(record(sc, params)[1].x_c1))) for sc in (vertical, table)]
    assert peak[0] > 0.2 and peak[1] < peak[0]


def test_blocked_joint_on_the_coupled_arm_is_isolated_and_the_supervisor_recovers():
    # observer (a) at thresholds above the gravity/coupling mismatch (those the experiment
    # calibrates on the coupled arm): joint 3 blocks mid-move, is isolated alone, the supervisor
    # reaches the target with joints 1 and 2
    sc = one_scenario(fault=[0.0, 0.0, 1.0], onset=0.45)
    params = jaxfdi.sim.params.with_values(jaxfdi.default_params(), threshold=(3.0, 6.2, 9.3))
    m = jaxfdi.simulate(sc, params=params, n_steps=3000, dtype=jnp.float64, supervisor=True)
    np.testing.assert_array_equal(np.asarray(m.alarm), [False, False, True])
    assert bool(m.isolation_correct) and float(m.theta0_hat[2]) == float(m.theta0_true[2])  # noise off: exact
    assert bool(m.replanned) and not bool(m.alarm_unreachable) and float(m.final_tip_error) < 1e-4


def test_rigid_model_sees_the_lock_first_and_the_coupling_after():
    # observer (b): the blocked joint alarms first, with its blocking angle; the healthy joint 2,
    # whose dynamics the lock changed, alarms 12 ms later (docs: why (b) does not isolate)
    sc = one_scenario(fault=[0.0, 0.0, 1.0], onset=0.45)
    m = jaxfdi.simulate(sc, params=jaxfdi.default_params(model="rigid"), n_steps=3000, dtype=jnp.float64)
    t = np.asarray(m.alarm_time)
    assert np.argmin(t) == 2 and t[2] < 0.47 and float(m.theta0_hat[2]) == float(m.theta0_true[2])
    assert bool(m.alarm[1]) and t[1] > t[2] and not bool(m.isolation_correct)


def test_sampled_rigid_batch_is_mismatched_validated_and_batch_invariant():
    sc = jaxfdi.sample_scenarios(8, seed=3, plant="rigid", payload=0.5)
    base = with_payload(rigid_arm(), 0.5)
    rel = np.asarray(sc.plant.masses) / np.asarray(base.masses)
    assert np.all(np.abs(rel - 1) <= 0.05) and np.ptp(rel) > 0.01
    np.testing.assert_array_equal(np.asarray(sc.plant.lengths), np.broadcast_to(base.lengths, (8, 3)))
    whole = jaxfdi.simulate(sc, n_steps=400, dtype=jnp.float64)
    half = jaxfdi.simulate(jax.tree_util.tree_map(lambda x: np.asarray(x)[4:], sc), n_steps=400, dtype=jnp.float64)
    # two batch sizes are two programs: the same numbers to float64 rounding (measured: 1 ulp)
    np.testing.assert_allclose(np.asarray(whole.final_theta)[4:], np.asarray(half.final_theta), rtol=1000 * np.finfo(np.float64).eps, atol=0)


def test_simulator_with_unrolled_rk4_stages_gives_the_numbers_of_the_looped_one():
    # the default layout writes the coupled arm's RK4 stages out; the compile-lean one keeps
    # them a loop (and compiles with the classic emitters): the same trajectory to float64
    # rounding, the same events. Two layouts are two programs (the layout is in the cache key).
    from jaxfdi.sim import run

    sc = one_scenario(fault=[0.0, 0.0, 1.0], onset=0.45)
    params = jaxfdi.sim.params.with_values(jaxfdi.default_params(), threshold=(3.0, 6.2, 9.3))
    before = run.compiled_runner.cache_info().currsize
    looped, traj = jaxfdi.simulate(sc, params=params, n_steps=800, record=True, dtype=jnp.float64, layout=jaxfdi.fusion.LEAN)
    written_out, traj_u = jaxfdi.simulate(sc, params=params, n_steps=800, record=True, dtype=jnp.float64, layout=jaxfdi.fusion.SIMULATOR)
    assert run.compiled_runner.cache_info().currsize >= before + 1
    assert bool(looped.detected) and bool(looped.isolation_correct)
    for name in ("detected", "detection_time", "alarm", "alarm_time", "isolation_correct", "false_alarm", "diagnosis"):
        np.testing.assert_array_equal(np.asarray(getattr(written_out, name)), np.asarray(getattr(looped, name)))
    np.testing.assert_allclose(np.asarray(traj_u.theta), np.asarray(traj.theta), rtol=0, atol=1e-12)


def test_payload_moves_the_last_links_centre_of_mass_and_inertia():
    arm = rigid_arm()
    loaded = with_payload(arm, 2.0)
    m, c, inertia, length = 1.0, 0.3, 0.03, 0.6
    com = (m * c + 2.0 * length) / 3.0
    assert np.isclose(loaded.masses[-1], 3.0) and np.isclose(loaded.com[-1], com)
    assert np.isclose(loaded.inertia[-1], inertia + m * (c - com) ** 2 + 2.0 * (length - com) ** 2)
    np.testing.assert_array_equal(loaded.masses[:2], arm.masses[:2])


@pytest.mark.parametrize(
    "build, match",
    [
        (lambda: one_scenario(plant=dataclasses.replace(rigid_arm(), masses=np.array([3.0, -2.0, 1.0]))), r"rigid\.masses = -2"),
        (lambda: one_scenario(plant=dataclasses.replace(rigid_arm(), com=np.array([0.5, 0.9, 0.3]))), r"rigid\.com \(joint 2\) = 0\.9"),
        (lambda: one_scenario(plant=dataclasses.replace(rigid_arm(), substeps=0)), r"substeps"),
        (lambda: jaxfdi.sample_scenarios(4, plant="lagrange"), r"plant must be 'servo' or 'rigid'"),
        (lambda: jaxfdi.sample_scenarios(4, payload=1.0), r"payload"),
        (lambda: jaxfdi.default_params(model="lagrange"), r"model must be 'servo', 'rigid'"),
        (lambda: rigid_arm(viscous=-0.1), r"rigid\.viscous"),
    ],
)
def test_bad_rigid_settings_are_refused(build, match):
    with pytest.raises(ValueError, match=match):
        jaxfdi.simulate(build(), n_steps=10)


def test_rigid_model_params_file_round_trip(tmp_path):
    params = jaxfdi.default_params(model=rigid_arm(gravity=0.0, substeps=2))
    path = jaxfdi.io.save_params(tmp_path / "p.json", params)
    back = jaxfdi.io.load_params(path)
    assert back.observer.model.substeps == 2 and float(back.observer.model.gravity) == 0.0
    np.testing.assert_array_equal(back.observer.model.masses, params.observer.model.masses)


def test_tuned_on_the_rigid_plant_then_swept_over_payload_and_gravity(tmp_path):
    # the features together: tune the gains on the coupled plant, save them, sweep the
    # coupled plant with them over payload and gravity, and check the sweep against simulate
    result = jaxfdi.tune(iterations=2, batch_size=16, n_steps=300, calibration_runs=0, recalibrate_every=0, plant="rigid", dtype=jnp.float64)
    assert len(result.history) == 2 and np.all(np.isfinite([h["objective"] for h in result.history]))
    moved = np.asarray(result.params.observer.k_r) != np.asarray(jaxfdi.default_params().observer.k_r)
    assert np.any(moved)  # the gradient through the coupled plant moved the gains
    params_file = jaxfdi.io.save_params(tmp_path / "rigid_tuned.json", result.params)
    spec = jaxfdi.sweep.load_sweep(
        dict(
            sweep=dict(name="rigid", plant="rigid", samples=4, steps=300, dtype="float64", params_file=str(params_file)),
            scenario=dict(payload=[0.0, 2.0], gravity=[0.0, 9.81]),
        )
    )
    jaxfdi.run_sweep(spec, tmp_path / "out")
    res = jaxfdi.sweep.load_results(spec, tmp_path / "out")
    assert sorted(set(res["payload"])) == [0.0, 2.0] and sorted(set(res["gravity"])) == [0.0, 9.81]
    scen, params, _ = jaxfdi.sweep.chunk_scenarios(spec, 0)
    assert isinstance(scen.plant, jaxfdi.dynamics.RigidArm)
    heavy = np.asarray(scen.plant.masses)[:, -1] > 2.0
    np.testing.assert_array_equal(heavy, np.asarray(res["payload"]) == 2.0)
    direct = jaxfdi.simulate(scen, params=params, n_steps=300, dtype=jnp.float64)
    np.testing.assert_array_equal(np.asarray(direct.final_theta)[:, 0], res["final_theta_1"])


def test_rigid_only_sweep_factors_need_the_rigid_plant():
    with pytest.raises(ValueError, match=r"scenario\.payload needs the coupled arm: set sweep\.plant = 'rigid'"):
        jaxfdi.sweep.load_sweep(dict(sweep=dict(name="x"), scenario=dict(payload=1.0)))
    with pytest.raises(ValueError, match=r"sweep\.plant must be one of 'servo', 'rigid'"):
        jaxfdi.sweep.load_sweep(dict(sweep=dict(name="x", plant="lagrange")))


def test_cli_refuses_bad_rigid_settings(tmp_path, capsys):
    from jaxfdi.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text('[sweep]\nname = "b"\nplant = "rigid"\n[scenario]\npayload = -1.0\n')
    assert main(["sweep", str(bad), "--out", str(tmp_path / "out")]) == 2
    assert "error: scenario.payload" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
    with pytest.raises(SystemExit) as exc:  # argparse: an unknown plant
        main(["tune", "--plant", "lagrange"])
    assert exc.value.code == 2 and "invalid choice: 'lagrange'" in capsys.readouterr().err
