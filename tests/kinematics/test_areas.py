"""``jaxfdi.kinematics.areas``: fault-zone areas by Green's theorem against closed forms and a grid
count."""

import numpy as np

import jaxfdi


def closed_form_area(joint, angle, l=(1.0, 0.8, 0.6)):
    """One joint blocked, the other two in [0, pi/2]: the zone is a curve of monotonic radius
    rotated by a quarter turn, so its area is (pi/4) (r_max^2 - r_min^2)."""
    l1, l2, l3 = l
    if joint == 1:
        return np.pi / 2 * l2 * l3
    if joint == 2:
        P = l1 + l2 * np.exp(1j * angle)
        g = angle - np.angle(P)
        return np.pi / 2 * abs(P) * l3 * (np.cos(g) + np.sin(g))
    w = l2 + l3 * np.exp(1j * angle)
    d = np.angle(w)
    return np.pi / 2 * l1 * abs(w) * (np.cos(d) + np.sin(d))


def test_zone_areas_exact_against_closed_form_and_grid_count():
    arm = jaxfdi.Arm()
    joints = np.repeat([1, 2, 3], 4)
    angles = np.tile([0.0, 0.4, 1.1, np.pi / 2], 3)
    mask = np.eye(3, dtype=bool)[joints - 1]
    th = np.where(mask, angles[:, None], 0.0)
    # one zone_arcs batch (one compile): the 12 locks, zone 0 and two joints blocked
    mask = np.concatenate([mask, [[False] * 3, [True, True, False]]])
    th = np.concatenate([th, [[0.0] * 3, [0.3, 0.2, 0.0]]])
    area = jaxfdi.zone_areas(arm, mask, th)
    np.testing.assert_allclose(area[:12], [closed_form_area(j, a) for j, a in zip(joints, angles)], rtol=1e-7)
    assert area[13] == 0.0  # two joints blocked: the zone is an arc
    grid = jaxfdi.grid_area(arm, mask[[12, 5]], th[[12, 5]], n=256)
    np.testing.assert_allclose(grid, area[[12, 5]], rtol=0.01)
    assert area[12] > area[:12].max()  # zone 0 holds every fault zone
