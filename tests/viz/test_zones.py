"""``jaxfdi.viz.zones.plot_zone``: the grid cells of the reachable set filled, the border arcs drawn
where they are border. Stand-ins for the kinematics record what is asked (no compilation; the
kinematics are checked in ``tests/kinematics``)."""

import types

import numpy as np

from jaxfdi import Arm, Lock
from jaxfdi.viz import zones


def test_fill_arcs_and_axes(monkeypatch):
    asked = {}

    def is_reachable(arm, lock, points):  # a disk of radius 1 stands for the zone
        asked["points"] = np.asarray(points)
        return np.linalg.norm(points, axis=-1) <= 1.0

    t = np.linspace(0, np.pi / 2, 129)
    arcs = types.SimpleNamespace(
        radius=np.array([1.0, 0.0]), center=np.zeros((2, 2)), start=np.zeros(2), span=np.array([np.pi / 2, 0.0]), valid=np.array([True, True])
    )
    pts = np.stack([np.stack([np.cos(t), np.sin(t)], -1), np.zeros((129, 2))])
    on = np.stack([t < 1.0, np.zeros(129, bool)])  # only part of the arc is border
    monkeypatch.setattr(zones, "is_reachable", is_reachable)
    monkeypatch.setattr(zones, "border_samples", lambda arm, lock, n_samples: (pts, on, arcs))
    fig = zones.plot_zone(Arm(), Lock.free(), grid=30, color="tab:red", label="zone", extent=(-1.5, 1.5, -1.5, 1.5))
    ax = fig.axes[0]
    assert asked["points"].shape == (30, 30, 2)
    (image,) = ax.get_images()
    alpha = np.asarray(image.get_array())[..., 3]
    np.testing.assert_array_equal(alpha > 0, np.linalg.norm(asked["points"], axis=-1) <= 1.0)  # filled: exactly the reachable cells
    arc_line = ax.get_lines()[0]
    drawn = np.isfinite(arc_line.get_xdata())
    np.testing.assert_array_equal(drawn, on[0])  # the arc only where it is border
    assert arc_line.get_label() == "zone"
    assert ax.get_xlim() == (-1.5, 1.5) and ax.get_xlabel() == "x (m)" and ax.get_aspect() == 1.0
    # the arcs alone, on an axis given
    fig2 = zones.plot_zone(Arm(), Lock.free(), ax=ax, fill=False)
    assert fig2 is fig and len(ax.get_images()) == 1
