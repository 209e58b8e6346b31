"""``jaxfdi.kinematics.table``: the paper's stored fault-zone database against the exact solver."""

import functools

import jax.numpy as jnp
import numpy as np
import pytest

import jaxfdi
from jaxfdi import Lock
from jaxfdi.kinematics.table import build_zone_table, table_nearest, workspace_box
from kinematics.cases import ARM, fk_np

G, N = 10, 16  # small: 4800 exact solves in float64


@functools.cache
def table():
    return build_zone_table(ARM, G, N, dtype=np.float64)


def random_queries(n, seed):
    rng = np.random.default_rng(seed)
    k = rng.integers(0, 3, n)
    mask = np.eye(3, dtype=bool)[k]
    theta0 = rng.uniform(np.asarray(ARM.lower), np.asarray(ARM.upper), (n, 3))
    lo, hi = workspace_box(ARM)
    return Lock(mask, theta0), rng.uniform(lo, hi, (n, 2))


def test_workspace_box_holds_every_reachable_tip():
    lo, hi = workspace_box(ARM)
    axes = np.linspace(np.asarray(ARM.lower), np.asarray(ARM.upper), 181).T  # half a degree
    tips = fk_np(np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3))
    assert np.all(tips >= lo) and np.all(tips <= hi)
    margin = 2 * ARM.reach / 64
    np.testing.assert_allclose(lo, tips.min(0) - margin, atol=1e-3)  # tight: the margin, not the reach circle
    np.testing.assert_allclose(hi, tips.max(0) + margin, atol=1e-3)


def test_stored_answers_are_the_exact_ones_at_grid_angles_and_cell_centres():
    tab = table()
    assert tab.theta.shape == (3, G, N, N, 3) and tab.reach.shape == (3, G, N, N)
    assert tab.nbytes == tab.theta.nbytes + tab.reach.nbytes + tab.angles.nbytes + tab.origin.nbytes + tab.cell.nbytes
    rng = np.random.default_rng(1)
    k, g, iy, ix = (rng.integers(0, m, 200) for m in (3, G, N, N))
    centre = np.asarray(tab.origin) + np.asarray(tab.cell) * (np.stack([ix, iy], -1) + 0.5)
    mask = np.eye(3, dtype=bool)[k]
    theta0 = np.where(mask, np.asarray(tab.angles)[k, g][:, None], 0.0)
    res, covered = table_nearest(tab, ARM, Lock(mask, theta0), centre, refine=0)
    exact = jaxfdi.nearest_reachable(ARM, Lock(mask, theta0), centre)
    assert bool(jnp.all(covered))
    np.testing.assert_array_equal(np.asarray(res.reachable), np.asarray(exact.reachable))
    np.testing.assert_allclose(np.asarray(res.theta), np.asarray(exact.theta), atol=1e-12)
    np.testing.assert_allclose(np.asarray(res.point), fk_np(np.asarray(res.theta)), atol=1e-12)
    np.testing.assert_allclose(np.asarray(res.distance), np.asarray(exact.distance), atol=1e-12)


def test_refinement_reaches_reachable_targets_and_never_moves_away():
    lock, target = random_queries(4000, seed=2)
    exact = jaxfdi.nearest_reachable(ARM, lock, target)
    stored, _ = table_nearest(table(), ARM, lock, target, refine=0)
    refined, _ = table_nearest(table(), ARM, lock, target)  # refine=6
    d0, d6, de = (np.asarray(r.distance) for r in (stored, refined, exact))
    assert np.all(d6 <= d0 + 1e-15)  # a step is kept only where it comes closer
    assert np.all(d6 >= de - 1e-9)  # the table's answer is a reachable point: never closer than the optimum
    theta = np.asarray(refined.theta)
    np.testing.assert_allclose(theta[np.asarray(lock.mask)], np.asarray(lock.theta0)[np.asarray(lock.mask)])  # blocked at the true angle
    assert np.all((theta >= np.asarray(ARM.lower) - 1e-12) & (theta <= np.asarray(ARM.upper) + 1e-12))
    np.testing.assert_allclose(np.asarray(refined.point), fk_np(theta), atol=1e-12)
    reach = np.asarray(exact.reachable)
    assert 0.1 < reach.mean() < 0.9
    # reachable targets: reached to rounding in most queries; the rest start in a cell whose
    # stored branch cannot get there (the coarse 16 x 16 raster of this test)
    assert np.mean(d6[reach] < 1e-9) > 0.95
    assert np.mean(np.asarray(refined.reachable) == reach) > 0.95
    assert np.mean(np.asarray(stored.reachable) == reach) < np.mean(np.asarray(refined.reachable) == reach)


def test_finer_tables_answer_closer_to_the_exact_optimum():
    lock, target = random_queries(3000, seed=3)
    de = np.asarray(jaxfdi.nearest_reachable(ARM, lock, target).distance)
    fine = build_zone_table(ARM, 2 * G, 2 * N, dtype=np.float64)
    excess = [np.asarray(table_nearest(t, ARM, lock, target, refine=0)[0].distance) - de for t in (table(), fine)]
    assert np.mean(excess[1]) < 0.7 * np.mean(excess[0])


def test_locks_with_other_than_one_blocked_joint_are_not_covered():
    lock = Lock(np.array([[False] * 3, [True, True, False], [True, False, False]]), np.full((3, 3), 0.3))
    _, covered = table_nearest(table(), ARM, lock, np.array([[1.0, 1.0]] * 3))
    np.testing.assert_array_equal(np.asarray(covered), [False, False, True])


def test_bad_settings_are_named():
    with pytest.raises(ValueError, match="n_angles must be at least 2"):
        build_zone_table(ARM, 1, 8)
    with pytest.raises(ValueError, match="n_cells must be a positive integer"):
        build_zone_table(ARM, 4, 0)
    with pytest.raises(ValueError, match="joint 2 cannot move"):
        build_zone_table(jaxfdi.Arm(lower=(0.0, 0.5, 0.0), upper=(1.0, 0.5, 1.0)), 4, 4)
    with pytest.raises(ValueError, match="refine must be an integer >= 0"):
        table_nearest(table(), ARM, Lock.from_joints({1: 0.2}), np.array([1.0, 1.0]), refine=-1)
    with pytest.raises(ValueError, match="table does not fit this arm of 2 joints"):
        table_nearest(table(), jaxfdi.Arm(lengths=(1.0, 1.0), lower=(0.0, 0.0), upper=(1.0, 1.0)), Lock.from_joints({1: 0.2}, n_joints=2), np.array([1.0, 1.0]))
    with pytest.raises(ValueError, match="table must be a ZoneTable"):
        table_nearest({"theta": 1}, ARM, Lock.from_joints({1: 0.2}), np.array([1.0, 1.0]))
