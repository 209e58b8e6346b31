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
