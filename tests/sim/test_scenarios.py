"""``jaxfdi.sim.scenarios``: ``make_scenarios`` refuses bad fault settings, ``sample_scenarios``
draws reproducible batches that cycle through the fault matrices."""

from __future__ import annotations

import jax
import numpy as np
import pytest

import jaxfdi


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(clear=[0.3, np.inf, np.inf]), "clear must come after"),
        (dict(encoder_bias=[np.nan, 0, 0]), "encoder_bias"),
        (dict(stagger=[-0.1, 0, 0]), "stagger"),
        (dict(partial="glue"), "partial"),
        (dict(gripper_bias=[0.01]), "gripper_bias"),
    ],
)
def test_bad_fault_settings_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        jaxfdi.make_scenarios([0.3, 0.4, 0.5], [1.0, 1.1, 1.2], onset=0.5, **kwargs)


def test_sample_scenarios_cycles_the_fault_matrices_and_keeps_its_ranges():
    sc = jaxfdi.sample_scenarios(20, seed=3, duration_range=(0.5, 0.7), onset_range=(0.2, 0.4), mismatch=0.05)
    again = jaxfdi.sample_scenarios(20, seed=3, duration_range=(0.5, 0.7), onset_range=(0.2, 0.4), mismatch=0.05)
    for a, b in zip(jax.tree_util.tree_leaves(sc), jax.tree_util.tree_leaves(again)):
        np.testing.assert_array_equal(a, b)  # the seed fixes every draw
    other = jaxfdi.sample_scenarios(20, seed=4, duration_range=(0.5, 0.7), onset_range=(0.2, 0.4), mismatch=0.05)
    assert not np.array_equal(np.asarray(other.theta_goal), np.asarray(sc.theta_goal))
    # scenario i gets fault row i % 8 of every binary fault matrix
    np.testing.assert_array_equal(np.asarray(sc.fault), jaxfdi.all_fault_matrices(3)[np.arange(20) % 8])
    lo, hi = np.asarray(jaxfdi.Arm().lower), np.asarray(jaxfdi.Arm().upper)
    for angles in (np.asarray(sc.theta_start), np.asarray(sc.theta_goal)):
        assert np.all((angles >= lo) & (angles <= hi))
    d = np.asarray(sc.move_duration)
    assert np.all((d >= 0.5) & (d <= 0.7))
    frac = (np.asarray(sc.onset) - np.asarray(sc.move_start)) / d  # the onset falls during the motion
    assert np.all((frac >= 0.2 - 1e-12) & (frac <= 0.4 + 1e-12))
    faults = [[1, 0, 0], [0, 0, 1]]
    np.testing.assert_array_equal(np.asarray(jaxfdi.sample_scenarios(5, seed=0, faults=faults).fault), np.asarray(faults)[np.arange(5) % 2])


def test_mixed_faults_builds_each_kind_and_its_start():
    from jaxfdi.sim.scenarios import MIXED_KINDS, first_fault_time, mixed_faults

    sc, kinds = mixed_faults(6, seed=3)
    assert list(dict.fromkeys(kinds)) == list(MIXED_KINDS) and len(kinds) == 6 * len(MIXED_KINDS)
    fault, bias, clear = np.asarray(sc.fault), np.asarray(sc.sensor.bias), np.asarray(sc.clear)
    stagger, gripper = np.asarray(sc.stagger), np.asarray(sc.sensor.gripper_bias)
    by = lambda k: kinds == k  # noqa: E731
    assert np.all(fault[by("actuator")].sum(-1) == 1) and np.all(np.isinf(clear[by("actuator")]))
    assert np.all(fault[by("clearing")].sum(-1) == 1) and np.all(np.isfinite(clear[by("clearing")]).sum(-1) == 1)
    assert np.all(fault[by("double")].sum(-1) == 2) and np.all(np.sort(stagger[by("double")], -1)[:, -2:] == [0.0, 0.4])
    assert np.all(np.abs(bias[by("encoder")]).sum(-1) == 0.02) and np.all(fault[by("encoder")] == 0)
    stuck, drift = np.asarray(sc.sensor.stuck), np.abs(np.asarray(sc.sensor.drift))
    assert np.all(stuck[by("stuck")].sum(-1) == 1) and not stuck[~by("stuck")].any()
    assert np.all((drift[by("drift")].max(-1) >= 0.05) & (drift[by("drift")].max(-1) <= 0.2)) and not drift[~by("drift")].any()
    size = np.linalg.norm(gripper[by("gripper")], axis=-1)
    assert np.all((size >= 0.01) & (size <= 0.03))
    assert np.all(fault[by("none")] == 0) and np.all(bias[by("none")] == 0) and np.all(gripper[by("none")] == 0)
    start = first_fault_time(sc)
    assert np.all(np.isinf(start[by("none")])) and np.all(np.isfinite(start[~by("none")]))
    np.testing.assert_array_equal(start[by("encoder")], np.asarray(sc.sensor.onset)[by("encoder")].min(-1))
    np.testing.assert_allclose(clear[by("clearing")].min(-1) - start[by("clearing")], 0.3)
    with pytest.raises(ValueError, match="kinds"):
        mixed_faults(2, kinds=("actuator", "cosmic ray"))
