"""``jaxfdi.kinematics.optimal``: projected Adam for criteria with no closed form reaches the exact
distance, and a motion criterion moves the joints less."""

import numpy as np

import jaxfdi
from jaxfdi import Lock
from kinematics.cases import ARM, HI, LO, MASKS, N, random_lock


def test_optimal_reachable_matches_exact_distance():
    rng = np.random.default_rng(12)
    for code in (0, 1, 4, 6):
        lock = random_lock(rng, MASKS[code])
        targets = rng.uniform(-1, 2.5, (N, 2))
        exact = jaxfdi.nearest_reachable(ARM, lock, targets)
        opt = jaxfdi.optimal_reachable(ARM, lock, targets, n_starts=8, steps=300)
        assert np.all(np.asarray(opt.distance) >= np.asarray(exact.distance) - 1e-9)
        np.testing.assert_allclose(opt.distance, exact.distance, atol=1e-8)
        th = np.asarray(opt.theta)
        assert np.all(th >= LO) and np.all(th <= HI)
        np.testing.assert_allclose(th[:, MASKS[code]], np.broadcast_to(lock.theta0[MASKS[code]], th[:, MASKS[code]].shape))


def test_optimal_reachable_motion_criterion_moves_less():
    lock = Lock.from_joints({3: 0.3})
    current = np.array([0.2, 1.2, 0.3])
    target = np.array([1.5, 1.2])
    plain = jaxfdi.optimal_reachable(ARM, lock, target, n_starts=8, steps=300)
    crit = jaxfdi.motion_criterion(0.05, current)
    soft = jaxfdi.optimal_reachable(ARM, lock, target, crit, n_starts=8, steps=300)
    assert np.sum((np.asarray(soft.theta) - current) ** 2) <= np.sum((np.asarray(plain.theta) - current) ** 2) + 1e-9
