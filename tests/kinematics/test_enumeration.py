"""``jaxfdi.kinematics.enumeration``: the generic enumeration, which answers for arms of 1 and 2
joints, against closed forms (one free joint: an arc) and a brute force over the joint box."""

import numpy as np
from scipy.optimize import minimize

import jaxfdi
from jaxfdi import Arm, Lock

N = 12  # targets per call: one program per joint count


def nearest_on_arc(center, radius, a_lo, a_hi, target):
    """The nearest point to ``target`` of the arc ``center + radius e^{i a}``, a in [a_lo, a_hi] (closed form)."""
    d = target - center
    a = np.arctan2(d[1], d[0])
    a = a + 2 * np.pi * np.round((0.5 * (a_lo + a_hi) - a) / (2 * np.pi))  # the representative nearest the arc's middle
    if a_lo <= a <= a_hi:
        return center + radius * np.array([np.cos(a), np.sin(a)])
    ends = [center + radius * np.array([np.cos(b), np.sin(b)]) for b in (a_lo, a_hi)]
    return min(ends, key=lambda p: np.linalg.norm(p - target))


def brute_two_links(lengths, lo, hi, target, n_grid=401):
    """Dense grid over both joints, then bounded L-BFGS-B from the best grid points."""

    def tip(th):
        phi = np.cumsum(th, -1)
        return np.stack([np.sum(lengths * np.cos(phi), -1), np.sum(lengths * np.sin(phi), -1)], -1)

    g = np.stack(np.meshgrid(*(np.linspace(lo[i], hi[i], n_grid) for i in range(2)), indexing="ij"), -1).reshape(-1, 2)
    d = np.linalg.norm(tip(g) - target, axis=-1)
    best = np.inf
    for k in np.argsort(d)[:3]:
        res = minimize(lambda th: np.sum((tip(th) - target) ** 2), g[k], bounds=list(zip(lo, hi)), method="L-BFGS-B", options=dict(ftol=1e-20, gtol=1e-14))
        best = min(best, np.linalg.norm(tip(res.x) - target), d[k])
    return best


def targets(rng, reach):
    return rng.uniform(-1.3 * reach, 1.3 * reach, (N, 2))


def test_one_joint_is_an_arc():
    arm = Arm(lengths=(0.9,), lower=(-0.4,), upper=(2.0,))
    rng = np.random.default_rng(0)
    pts = targets(rng, 0.9)
    pts[0] = [0.0, 0.9]  # on the arc
    res = jaxfdi.nearest_reachable(arm, Lock.free(1), pts)
    want = np.stack([nearest_on_arc(np.zeros(2), 0.9, -0.4, 2.0, p) for p in pts])
    np.testing.assert_allclose(np.asarray(res.point), want, atol=1e-12)
    np.testing.assert_allclose(np.asarray(res.distance), np.linalg.norm(want - pts, axis=-1), atol=1e-12)
    assert bool(res.reachable[0]) and not np.any(np.asarray(res.reachable)[1:])
    assert np.all((np.asarray(res.theta) >= -0.4) & (np.asarray(res.theta) <= 2.0))


def test_two_joints_blocked_and_free_against_the_closed_form_and_the_brute_force():
    lengths, lo, hi = np.array([1.0, 0.7]), np.array([0.0, -1.0]), np.array([np.pi / 2, 1.5])
    arm = Arm(lengths=tuple(lengths), lower=tuple(lo), upper=tuple(hi))
    rng = np.random.default_rng(1)
    pts = targets(rng, lengths.sum())
    inside = rng.uniform(lo, hi, (3, 2))  # three reachable targets: tips of configurations in the box
    pts[:3] = np.stack([lengths @ np.cos(np.cumsum(inside, -1).T), lengths @ np.sin(np.cumsum(inside, -1).T)], -1)
    # joint 1 blocked at 0.3: an arc of radius l2 around the elbow
    blocked = jaxfdi.nearest_reachable(arm, Lock(np.array([True, False]), np.array([0.3, 0.0])), pts)
    elbow = lengths[0] * np.array([np.cos(0.3), np.sin(0.3)])
    want = np.stack([nearest_on_arc(elbow, lengths[1], 0.3 + lo[1], 0.3 + hi[1], p) for p in pts])
    np.testing.assert_allclose(np.asarray(blocked.point), want, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(blocked.theta)[:, 0], 0.3)
    # both free: the brute force over the joint box
    free = jaxfdi.nearest_reachable(arm, Lock.free(2), pts)
    brute = np.array([brute_two_links(lengths, lo, hi, p) for p in pts])
    d = np.asarray(free.distance)
    assert np.all(d <= brute + 1e-12)  # never farther than the brute force's best, which refines to about 1e-8 m
    far = brute > 1e-6
    np.testing.assert_allclose(d[far], brute[far], rtol=0, atol=1e-9)
    theta = np.asarray(free.theta)
    assert np.all((theta >= lo - 1e-12) & (theta <= hi + 1e-12))
    phi = np.cumsum(theta, -1)
    np.testing.assert_allclose(np.stack([np.sum(lengths * np.cos(phi), -1), np.sum(lengths * np.sin(phi), -1)], -1), np.asarray(free.point), atol=1e-12)
    np.testing.assert_array_equal(np.asarray(free.reachable), ~far)
    assert np.all(np.asarray(free.reachable)[:3])
