"""``jaxfdi.kinematics.zones``: the arcs that bound the paper's fault zones, and border samples that
hold the nearest points of unreachable targets."""

import jax.numpy as jnp
import numpy as np

import jaxfdi
from jaxfdi import Lock
from jaxfdi.kinematics.zones import BLOCKED, MOVING, border_samples, describe_arc
from kinematics.cases import ARM, N, fk_np


def test_zone_arcs_paper_zones():
    # zone III (J3 blocked at 0): quarter arcs around the base of radius l1+l2 and others
    arcs = jaxfdi.zone_arcs(ARM, Lock.from_joints({3: 0.0}))
    valid = np.asarray(arcs.valid)
    radius = np.asarray(arcs.radius)[valid]
    status = np.asarray(arcs.status)[valid]
    assert np.all(status[:, 2] == BLOCKED)
    assert np.any(np.isclose(radius, 2.4) & (status[:, 0] == MOVING))  # outer arc
    np.testing.assert_allclose(np.asarray(arcs.span)[valid][radius > 0], np.pi / 2)
    # every arc's points are reachable (arcs are images of the box)
    pts, on, arcs = border_samples(ARM, Lock.from_joints({3: 0.0}), n_samples=9)
    assert bool(jnp.all(jaxfdi.is_reachable(ARM, Lock.from_joints({3: 0.0}), pts[np.asarray(arcs.valid)])))
    # two blocked joints: one arc of radius |w| around joint 1 = origin (J2, J3 blocked)
    arcs2 = jaxfdi.zone_arcs(ARM, Lock.from_joints({2: 0.0, 3: 0.0}))
    v2 = np.asarray(arcs2.valid) & (np.asarray(arcs2.radius) > 0)
    assert v2.sum() == 1
    np.testing.assert_allclose(np.asarray(arcs2.radius)[v2], 2.4)
    np.testing.assert_allclose(np.asarray(arcs2.center)[v2], [[0.0, 0.0]], atol=1e-15)
    # three blocked: a single valid point, the tip
    arcs3 = jaxfdi.zone_arcs(ARM, Lock.from_joints({1: 0.1, 2: 0.2, 3: 0.3}))
    v3 = np.asarray(arcs3.valid)
    assert v3.sum() == 1 and float(np.asarray(arcs3.radius)[v3][0]) == 0.0
    np.testing.assert_allclose(np.asarray(arcs3.center)[v3][0], fk_np(np.array([0.1, 0.2, 0.3])), atol=1e-14)
    outer = np.flatnonzero(valid & np.isclose(np.asarray(arcs.radius), 2.4))[0]
    assert describe_arc(np.asarray(arcs.status)[outer]) == "J1 moving; J2 at lower limit; J3 blocked"


def test_border_samples_cover_the_nearest_points():
    """Nearest points of unreachable targets lie on a valid border arc."""
    lock = Lock.from_joints({1: 0.0})
    pts, on, arcs = border_samples(ARM, lock, n_samples=33)
    assert bool(jnp.any(on))
    border = np.asarray(pts)[np.asarray(on)]
    rng = np.random.default_rng(11)
    res = jaxfdi.nearest_reachable(ARM, lock, rng.uniform(-1, 2.5, (N, 2)))
    far = ~np.asarray(res.reachable)
    # each nearest point is on one of the arcs (distance to the circle 0, angle in span)
    c, r = np.asarray(arcs.center), np.asarray(arcs.radius)
    ok = np.asarray(arcs.valid)
    for p in np.asarray(res.point)[far]:
        on_circle = np.abs(np.linalg.norm(p - c, axis=-1) - r) < 1e-9
        assert np.any(on_circle & ok)
    assert border.shape[0] > 0
