"""The fault-tolerant supervisor (steps 1-4) inside the batched simulation."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

import jaxfdi
from jaxfdi.dynamics import rigid_arm
from jaxfdi.kinematics import build_zone_table
from jaxfdi.sim.supervisor import Supervisor, for_plant

ARM = jaxfdi.Arm()


def hand_batch():
    """Row 0: J3 blocks mid-move, target reachable with J1, J2. Row 1: J1 blocks early, far
    from the goal: unreachable. Row 2: fault-free. Row 3: J2 blocks after the move (never excited)."""
    start = np.array([[0.2, 0.3, 0.4], [0.1, 0.2, 0.3], [0.2, 0.2, 0.2], [0.3, 0.6, 0.2]])
    goal = np.array([[0.9, 1.0, 1.2], [1.4, 0.3, 0.2], [1.0, 0.5, 1.1], [0.9, 0.9, 0.9]])
    return jaxfdi.make_scenarios(
        start,
        goal,
        move_duration=1.0,
        fault=[[0, 0, 1], [1, 0, 0], [0, 0, 0], [0, 1, 0]],
        onset=[0.5, 0.3, np.inf, 1.5],
        encoder_noise=2e-4,
        seed=[1, 2, 3, 4],
    )


@pytest.fixture(scope="module")
def runs():
    sc = hand_batch()
    sup = jaxfdi.simulate(sc, n_steps=3000, dtype=jnp.float64, supervisor=True)
    plain = jaxfdi.simulate(sc, n_steps=3000, dtype=jnp.float64)
    return sc, sup, plain


def test_reachable_target_is_recovered_with_healthy_joints(runs):
    sc, m, plain = runs
    assert bool(m.isolation_correct[0]) and bool(m.replanned[0])
    assert not bool(m.alarm_unreachable[0]) and not bool(m.truly_unreachable[0])
    assert float(m.final_tip_error[0]) < 1e-3  # reached the target with J1, J2
    assert float(m.final_tip_error[0]) < 0.01 * float(plain.final_tip_error[0])
    np.testing.assert_allclose(float(m.final_theta[0, 2]), float(m.theta0_true[0, 2]))  # J3 never moved again
    assert 0.0 < float(m.recovery_time[0]) < 1.5


def test_the_stored_zone_table_takes_the_same_decisions(runs):
    # the paper's step-1 database in place of the exact solver: the same re-plans and alarms,
    # the reachable target reached, the unreachable one's nearest point within the table's error
    sc, exact, _ = runs
    m = jaxfdi.simulate(sc, n_steps=3000, dtype=jnp.float64, supervisor=Supervisor(table=build_zone_table(ARM, 46, 32, dtype=np.float64)))
    for name in ("replanned", "alarm_unreachable", "isolation_correct"):
        np.testing.assert_array_equal(np.asarray(getattr(m, name)), np.asarray(getattr(exact, name)), err_msg=name)
    # after a re-plan the paths differ by the answers' rounding: k_hat to float64 rounding
    np.testing.assert_allclose(np.asarray(m.k_hat), np.asarray(exact.k_hat), rtol=1e-9, atol=1e-12)
    assert float(m.final_tip_error[0]) < 1e-3
    assert float(exact.excess_error[1]) <= float(m.excess_error[1]) < 0.01
    np.testing.assert_array_equal(np.asarray(m.final_tip[2:]), np.asarray(exact.final_tip[2:]))  # no re-plan, same program


def test_unreachable_target_raises_alarm_and_goes_to_nearest_point(runs):
    sc, m, _ = runs
    assert bool(m.alarm_unreachable[1]) and bool(m.truly_unreachable[1]) and bool(m.alarm_correct[1])
    lock = jaxfdi.Lock(np.array([True, False, False]), np.array([float(m.theta0_true[1, 0]), 0.0, 0.0]))
    target = np.asarray(jaxfdi.forward_kinematics(ARM, sc.theta_goal[1]))
    best = jaxfdi.nearest_reachable(ARM, lock, target, np.asarray(m.final_theta[1]))
    assert float(best.distance) > 0.05  # a real alarm, far from the zone
    np.testing.assert_allclose(float(m.optimal_tip_error[1]), float(best.distance), atol=1e-9)
    assert np.linalg.norm(np.asarray(m.final_tip[1]) - np.asarray(best.point)) < 1e-3
    assert float(m.excess_error[1]) < 1e-3


def test_fault_free_and_unexcited_rows_are_left_alone(runs):
    sc, m, plain = runs
    for i in (2, 3):
        assert not bool(m.replanned[i]) and not bool(m.alarm_unreachable[i])
        np.testing.assert_allclose(m.final_theta[i], plain.final_theta[i], atol=1e-12)
    assert float(m.optimal_tip_error[2]) < 1e-12
    # the unexcited blocked joint ends where it blocked; the target is then unreachable, and
    # no alarm was raised because nothing revealed the fault (its signature stayed below h:
    # undetectable or, within the noise of h, marginal; never counted as a miss)
    assert not np.any(np.asarray(m.excited[3])) and not bool(m.detected[3]) and not bool(m.missed[3])
    assert bool(m.undetectable[3]) or bool(m.marginal[3])


def test_fdi_metrics_before_replanning_match_plain_run(runs):
    _, m, plain = runs
    for name in ("detected", "detection_delay", "false_alarm", "theta0_true"):
        np.testing.assert_array_equal(np.asarray(getattr(m, name)), np.asarray(getattr(plain, name)), err_msg=name)
    assert np.isnan(np.asarray(plain.optimal_tip_error)).all()  # not computed without the supervisor
    filled = jaxfdi.with_optimal_error(plain, hand_batch())
    np.testing.assert_allclose(filled.optimal_tip_error, m.optimal_tip_error, atol=1e-9)


def test_one_slot_per_tick_still_serves_every_isolated_scenario():
    # 24 scenarios whose J3 blocks at the same instant: one re-plan per 5 ms tick
    sc = jaxfdi.make_scenarios(
        np.full((24, 3), 0.2), np.linspace([0.8, 0.9, 1.2], [1.0, 0.5, 1.4], 24), move_duration=1.0, fault=[0, 0, 1], onset=0.4, seed=np.arange(24)
    )
    m = jaxfdi.simulate(sc, n_steps=2500, supervisor=jaxfdi.Supervisor(slots=1, period=5))
    assert np.all(np.asarray(m.isolation_correct)) and np.all(np.asarray(m.replanned))
    # the re-plan instants t0 = onset + recovery - duration are 24 distinct ticks
    ends = np.asarray(m.recovery_time)
    assert np.all(np.isfinite(ends)) and np.all(np.asarray(m.final_tip_error) < 2e-3)


def test_replan_starts_on_a_supervisor_tick():
    sc = dataclasses.replace(hand_batch(), encoder_noise=np.zeros(4))
    sup = jaxfdi.Supervisor(period=20, probe=0.0)  # no probe: the held set point is constant
    m, tr = jaxfdi.simulate(jax_take(sc, [0]), n_steps=2000, record=True, dtype=jnp.float64, supervisor=sup)
    v = np.asarray(tr.setpoint)[0]
    alarm_step = int(round(float(m.alarm_time[0, 2]) / 1e-3))
    # J3's set point follows the old move until the re-plan, then holds the blocking position
    moving = np.nonzero(np.abs(np.diff(v[:, 2])) > 0)[0]
    replan_step = moving[-1] + 1
    assert replan_step % 20 == 0 and 0 < replan_step - alarm_step <= 20
    np.testing.assert_allclose(v[replan_step, 2], float(m.theta0_hat[0, 2]), atol=1e-12)


def jax_take(sc, rows):
    import jax

    return jax.tree_util.tree_map(lambda x: np.asarray(x)[rows], sc)


def test_tip_targets_and_bad_input():
    sc = jaxfdi.make_scenarios(start_tip=[1.5, 1.0], goal_tip=[0.5, 1.8])
    np.testing.assert_allclose(np.asarray(jaxfdi.forward_kinematics(ARM, sc.theta_goal)), [0.5, 1.8], atol=1e-9)
    with pytest.raises(ValueError, match="conceivable reach"):
        jaxfdi.make_scenarios(start_tip=[1.5, 1.0], goal_tip=[3.0, 0.0])
    with pytest.raises(ValueError, match="finite"):
        jaxfdi.make_scenarios(start_tip=[1.5, 1.0], goal_tip=[np.inf, 0.0])
    with pytest.raises(ValueError, match="fault-free workspace"):
        jaxfdi.make_scenarios(start_tip=[1.5, 1.0], goal_tip=[0.1, 0.1])
    with pytest.raises(ValueError, match="theta_goal"):
        jaxfdi.make_scenarios([0.1, 0.1, 0.1], [0.1, 2.0, 0.1], arm=ARM)
    with pytest.raises(ValueError, match="exactly one"):
        jaxfdi.make_scenarios([0.1, 0.1, 0.1], [0.1, 0.2, 0.1], goal_tip=[1.0, 1.0])
    with pytest.raises(ValueError, match="supervisor.speed"):
        jaxfdi.simulate(hand_batch(), n_steps=10, supervisor=jaxfdi.Supervisor(speed=-1.0))
    with pytest.raises(ValueError, match="supervisor.rigid_min_duration"):
        jaxfdi.simulate(hand_batch(), n_steps=10, supervisor=jaxfdi.Supervisor(rigid_min_duration=0.0))
    with pytest.raises(ValueError, match="supervisor.table must be a ZoneTable"):
        jaxfdi.simulate(hand_batch(), n_steps=10, supervisor=jaxfdi.Supervisor(table=np.zeros(3)))
    small = build_zone_table(ARM, 2, 2)
    with pytest.raises(ValueError, match="supervisor.table needs the solver program of its own"):
        jaxfdi.simulate(hand_batch(), n_steps=10, supervisor=jaxfdi.Supervisor(table=small, inline=True))


def test_replanned_set_point_is_smooth_and_healthy_joints_raise_no_alarm():
    # J1 blocks mid-move, at full speed: the re-plan starts from the set point's position,
    # velocity and acceleration, so the command has no step or kink
    sc = jaxfdi.make_scenarios([0.1, 0.2, 0.3], [1.4, 1.2, 1.3], move_duration=1.0, fault=[1, 0, 0], onset=0.45, encoder_noise=2e-4, seed=7)
    m, tr = jaxfdi.simulate(sc, n_steps=2500, dtype=jnp.float64, supervisor=True, record=True)
    assert bool(m.replanned) and bool(m.isolation_correct) and not bool(m.false_alarm)
    v = np.asarray(tr.setpoint)[:, 1:]  # the healthy joints
    dt = 1e-3
    vel = np.diff(v, axis=0) / dt
    acc = np.diff(vel, axis=0) / dt
    # the largest sample-to-sample change of the acceleration is that of a smooth quintic
    # (jerk * dt), not a jump: a restart from rest would change the velocity by ~1 rad/s at once
    assert np.max(np.abs(np.diff(vel, axis=0))) < 0.05
    assert np.max(np.abs(np.diff(acc, axis=0))) < 2.0


def test_coupled_arm_replans_last_long_enough_to_settle():
    # the coupled arm (nominal, gravity on) moves into a stretched pose; J3 blocks mid-move and
    # J1, J2 re-plan a short move. The PI loops' J1-J2 mode is lightly damped there (damping
    # ratio ~0.15): a 0.25 s re-plan (the servos' floor) rings it, still > 2 mm at the tip 1 s
    # later; the coupled arm's floor (0.6 s) leaves it below 1 mm. Four rows in float64, as
    # hand_batch: the optimal-error pass compiled for the fixture serves here too
    sc = jaxfdi.make_scenarios(
        [1.3, 1.29, 0.66], [0.1, 0.21, 0.0], move_duration=1.0, fault=[0, 0, 1], onset=0.7, plant=rigid_arm(), encoder_noise=2e-4, seed=[1, 2, 3, 4]
    )
    params = jaxfdi.default_params(generator="torque")
    new = jaxfdi.simulate(sc, params=params, n_steps=2000, dtype=jnp.float64, supervisor=True)
    old = jaxfdi.simulate(sc, params=params, n_steps=2000, dtype=jnp.float64, supervisor=Supervisor(rigid_min_duration=0.25))
    for m in (new, old):
        assert np.all(np.asarray(m.isolation_correct)) and not np.any(np.asarray(m.truly_unreachable))
    np.testing.assert_array_equal(np.asarray(new.alarm_time), np.asarray(old.alarm_time))  # the same FDI up to the re-plan
    assert np.all(np.asarray(old.recovery_time) < 0.3) and np.all(np.asarray(old.excess_error) > 2e-3)
    assert np.all(np.asarray(new.recovery_time) >= 0.6) and np.all(np.asarray(new.excess_error) < 1e-3)


def test_rigid_floor_leaves_the_servos_alone(runs):
    sup = Supervisor(min_duration=0.3)
    assert for_plant(sup, servo=True) is sup
    assert float(for_plant(sup, servo=False).min_duration) == pytest.approx(0.6)
    assert float(for_plant(Supervisor(min_duration=0.9), servo=False).min_duration) == pytest.approx(0.9)  # the longer floor
    sc, m, _ = runs
    slow = jaxfdi.simulate(sc, n_steps=3000, dtype=jnp.float64, supervisor=Supervisor(rigid_min_duration=5.0))
    for name in ("final_theta", "recovery_time", "excess_error"):
        np.testing.assert_array_equal(np.asarray(getattr(slow, name)), np.asarray(getattr(m, name)), err_msg=name)
