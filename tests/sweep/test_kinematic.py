"""``jaxfdi.sweep.kinematic``: a zone-area sweep lays out one row per blocked joint and angle,
asks the kinematics for their areas and writes the table; a reach map sorts a grid of targets
into outside zone 0, predicted to recover and predicted alarm. The areas themselves are checked
against closed forms in ``tests/kinematics/test_areas.py``; here stand-ins record what the
sweep asks (no compilation)."""

import numpy as np

from jaxfdi import io
from jaxfdi import sweep as sw
from jaxfdi.sweep import kinematic


def test_zone_area_sweep_rows_table_grid_check_and_files(tmp_path, monkeypatch):
    asked, grid_asked = [], []

    def areas(arm, mask, theta):  # a stand-in: a number that names the row (joint + angle), 10 for zone 0
        asked.append((np.array(mask), np.array(theta)))
        return np.where(mask.any(-1), np.argmax(mask, -1) + 1 + np.sum(theta, -1), 10.0)

    def grid(arm, mask, theta, n):
        grid_asked.append((np.array(mask), n))
        return areas(arm, mask, theta) + 0.5

    monkeypatch.setattr(kinematic, "zone_areas", areas)
    monkeypatch.setattr(kinematic, "grid_area", grid)
    spec = sw.load_sweep(dict(sweep=dict(kind="zone_area", name="z"), zone_area=dict(joints=[1, 3], angles=dict(num=5), grid_check=40)))
    got = sw.run_zone_area(spec, tmp_path)
    mask, theta = asked[0]
    lim = np.linspace(0.0, np.pi / 2, 5)
    np.testing.assert_array_equal(mask, np.eye(3, dtype=bool)[[0] * 5 + [2] * 5])  # one blocked joint per row
    np.testing.assert_allclose(theta[mask], np.tile(lim, 2))
    assert not np.any(theta[~mask]) and not asked[1][0].any()  # then zone 0, no joint blocked
    t = got["table"]
    np.testing.assert_array_equal(t["joint"], [1] * 5 + [3] * 5)
    np.testing.assert_allclose(t["angle_deg"], np.degrees(np.tile(lim, 2)))
    np.testing.assert_allclose(t["area_m2"], np.r_[1 + lim, 3 + lim])
    np.testing.assert_allclose(t["area_fraction_of_zone0"], t["area_m2"] / 10.0)
    # the grid count at the first, middle and last angle of each joint, and for zone 0
    checked = np.flatnonzero(np.isfinite(t["grid_area_m2"]))
    np.testing.assert_array_equal(checked, [0, 2, 4, 5, 7, 9])
    np.testing.assert_allclose(t["grid_area_m2"][checked], t["area_m2"][checked] + 0.5)
    assert [n for _, n in grid_asked] == [40, 40] and got["zone0_grid_area_m2"] == 10.5
    assert got["files"] == ["zone_areas.csv", "zone_areas.npz"]
    np.testing.assert_allclose(io.load_csv(tmp_path / "zone_areas.csv")["area_m2"].astype(float), t["area_m2"])
    with np.load(tmp_path / "zone_areas.npz") as z:
        assert float(z["zone0_area_m2"]) == 10.0
    assert io.read_json(tmp_path / "done.json", "done")["config_hash"] == spec.config_hash


def test_reach_map_categories_counts_and_files(tmp_path, monkeypatch):
    # stand-ins: zone 0 is the disk of radius 2, the blocked arm reaches the disk of radius 1
    def reachable(arm, mask, theta, pts):
        assert not np.any(mask)  # zone 0: no joint blocked
        return np.linalg.norm(pts, axis=-1) <= 2.0

    def nearest(arm, mask, theta, pts):
        np.testing.assert_array_equal(mask, np.broadcast_to([False, True, False], mask.shape))  # joint 2 ...
        np.testing.assert_array_equal(theta[:, 1], 0.5)  # ... blocked at 0.5 rad
        r = np.linalg.norm(pts, axis=-1)
        return None, r <= 1.0, np.maximum(r - 1.0, 0.0)

    monkeypatch.setattr(kinematic, "reachable_chunked", reachable)
    monkeypatch.setattr(kinematic, "nearest_chunked", nearest)
    spec = sw.load_sweep(dict(sweep=dict(kind="reach_map", name="r"), reach_map=dict(joint=2, angle=0.5, resolution=9)))
    got = sw.run_reach_map(spec, tmp_path)
    m = got["map"]
    np.testing.assert_allclose(m["x"], np.linspace(-2.4, 2.4, 9))  # over [-reach, reach]
    X, Y = np.meshgrid(m["x"], m["y"], indexing="xy")
    r = np.hypot(X, Y)
    np.testing.assert_array_equal(m["category"], np.where(r > 2.0, 0, np.where(r <= 1.0, 1, 2)))
    np.testing.assert_allclose(m["optimal_error"], np.where(r > 2.0, np.nan, np.maximum(r - 1.0, 0.0)))
    assert got["counts"] == {k: int(np.sum(m["category"] == i)) for i, k in enumerate(("outside_zone0", "predicted_recovers", "predicted_alarm"))}
    assert sum(got["counts"].values()) == 81 and got["files"] == ["reach_map.npz", "reach_map.csv"]
    back = io.load_csv(tmp_path / "reach_map.csv")
    np.testing.assert_array_equal(back["category"].astype(int), m["category"].ravel())
