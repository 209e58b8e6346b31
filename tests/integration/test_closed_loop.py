"""The diagnosis steers the supervisor (section 5 with steps 1-4): held-out batches with the
default noise (encoders 2e-4 rad, gripper 1 mm), 5 % plant mismatch, onsets during the moves
and the gripper among the outputs. One supervised program serves every kind of run."""

import jax
import numpy as np
import pytest

import jaxfdi
from jaxfdi.sim.scenarios import mixed_faults

N_KIND = 128  # runs per faulty kind (at least 120 for a 95 % claim to mean something)
N_FREE = 1000  # fault-free runs: no action in any of them is >= 99.9 % without action
OUTPUTS = ("theta1", "theta2", "theta3", "gripper")


@pytest.fixture(scope="module")
def runs():
    # seeds no default or test was tuned or calibrated on
    sc, kinds = mixed_faults(N_KIND, seed=901, kinds=("actuator", "encoder", "stuck", "drift", "gripper", "clearing"))
    free = jaxfdi.sample_scenarios(N_FREE, seed=904, faults=[[0, 0, 0]])
    sc = jax.tree_util.tree_map(lambda a, b: np.concatenate([np.asarray(a), np.asarray(b)]), sc, free)
    kinds = np.concatenate([kinds, np.full(N_FREE, "none")])
    m = jaxfdi.simulate(sc, params=jaxfdi.default_params(outputs=OUTPUTS), n_steps=3000, supervisor=True)
    return sc, m, kinds


@pytest.mark.parametrize("kind", ["encoder", "stuck", "drift"])
def test_a_faulty_encoder_is_worked_around_without_locking_its_joint(runs, kind):
    """A bias of 0.02 rad, a stuck reading, a drift of 0.05-0.2 rad/s."""
    sc, m, kinds = runs
    e = kinds == kind
    faulty = np.isfinite(np.asarray(sc.sensor.onset))[e]
    err = np.asarray(m.final_tip_error)[e]
    assert np.mean(err < 1e-3) >= 0.95, np.percentile(err, [50, 95])
    assert not np.any(np.asarray(m.replanned)[e])  # no joint locked, no re-plan
    replaced = np.asarray(m.encoder_replaced)[e]
    assert np.all(replaced == faulty)  # the faulty encoder, and only it
    t = np.asarray(m.replace_time)[e]
    onset = np.asarray(sc.sensor.onset)[e].min(-1)
    assert np.all((t > onset) & (t < onset + 0.3))  # within the diagnosis' wait of the onset


def test_a_permanent_block_still_ends_near_the_best_reachable_point(runs):
    _, m, kinds = runs
    b = kinds == "actuator"
    assert np.mean(np.asarray(m.excess_error)[b] < 1e-3) >= 0.95
    assert not np.any(np.asarray(m.encoder_replaced)[b]) and not np.any(np.asarray(m.releases)[b])  # a jam holds: never released
    codes = np.asarray(m.diagnosis)[b]
    assert np.mean((codes >= 1) & (codes <= 3)) >= 0.95  # A1..A3: decided as actuators


def test_a_gripper_bias_changes_no_plan(runs):
    _, m, kinds = runs
    g = kinds == "gripper"
    assert not np.any(np.asarray(m.replanned)[g]) and not np.any(np.asarray(m.encoder_replaced)[g])
    assert np.mean(np.asarray(m.final_tip_error)[g] < 1e-3) >= 0.95


def test_a_jam_that_clears_is_released_and_the_target_reached(runs):
    sc, m, kinds = runs
    c = kinds == "clearing"
    assert np.mean(np.asarray(m.final_tip_error)[c] < 1e-3) >= 0.95
    released = np.asarray(m.releases)[c] > 0
    assert released.mean() >= 0.95
    clear = np.min(np.asarray(sc.clear)[c], -1)
    assert np.all(np.asarray(m.release_time)[c][released] > clear)  # not before the joint is free


def test_fault_free_runs_raise_no_action(runs):
    _, m, kinds = runs
    f = kinds == "none"
    acted = np.asarray(m.replanned)[f] | np.asarray(m.encoder_replaced)[f].any(-1) | np.asarray(m.alarm_unreachable)[f]
    assert acted.sum() == 0  # 0 of 1000


def test_with_the_encoders_alone_the_ambiguous_policy_applies():
    """Fig. 2's outputs cannot tell an actuator from an encoder on the same joint: every alarm
    is ambiguous, ``Supervisor(ambiguous="stop")`` holds the whole arm and raises the alarm,
    and no encoder is ever replaced (no encoder action on an actuator fault, or the reverse)."""
    sc, _ = mixed_faults(64, seed=902, kinds=("actuator", "encoder"))
    m = jaxfdi.simulate(sc, n_steps=3000, supervisor=jaxfdi.Supervisor(ambiguous="stop"))
    assert not np.any(np.asarray(m.encoder_replaced))
    alarmed = np.isfinite(np.asarray(m.alarm_time)).any(-1)
    assert alarmed.mean() > 0.9
    assert np.all(np.asarray(m.replanned)[alarmed] & np.asarray(m.alarm_unreachable)[alarmed])
    # held where it was: the joints' travel after the stop is the settling of the hold alone
    assert np.all(np.asarray(m.final_tip_error)[alarmed] > 1e-3)


def test_bad_policy_settings_name_the_field():
    sc = jaxfdi.sample_scenarios(2, seed=0)
    with pytest.raises(ValueError, match="supervisor.ambiguous"):
        jaxfdi.simulate(sc, n_steps=10, supervisor=jaxfdi.Supervisor(ambiguous="wait"))
    with pytest.raises(ValueError, match="supervisor.probe_period"):
        jaxfdi.simulate(sc, n_steps=10, supervisor=jaxfdi.Supervisor(probe_period=0.0))
    with pytest.raises(ValueError, match="supervisor.probe"):
        jaxfdi.simulate(sc, n_steps=10, supervisor=jaxfdi.Supervisor(probe=-0.01))
    with pytest.raises(ValueError, match="virtual_time"):
        jaxfdi.default_params(outputs=OUTPUTS, virtual_time=0.0)
