"""``jaxfdi.viz.sweep``: the figures of kinematic sweeps drawn from hand-made results (no
kinematics run): zone areas per blocked joint with their grid checks, and the reach map."""

import numpy as np

from jaxfdi import sweep as sw
from jaxfdi.viz import sweep as viz_sweep


def capture(monkeypatch):
    shown = []
    save = viz_sweep.save_figure

    def spy(fig, path, **kw):
        shown.append(fig)
        return save(fig, path, **kw)

    monkeypatch.setattr(viz_sweep, "save_figure", spy)
    return shown


def test_zone_area_lines_and_grid_marks(tmp_path, monkeypatch):
    shown = capture(monkeypatch)
    spec = sw.load_sweep(dict(sweep=dict(kind="zone_area", name="z"), zone_area=dict(joints=[1, 2], angles=dict(num=3), grid_check=0)))
    table = dict(joint=np.array([1, 1, 1, 2, 2, 2]), angle_deg=np.tile([0.0, 45.0, 90.0], 2), area_m2=np.array([0.75, 0.75, 0.75, 1.0, 0.9, 0.8]))
    table["grid_area_m2"] = np.array([0.76, np.nan, np.nan, np.nan, 0.91, np.nan])
    (path,) = viz_sweep.sweep_figures(spec, dict(table=table, zone0_area_m2=1.2), tmp_path)
    assert path == tmp_path / "zone_areas.png" and path.is_file()
    ax = shown[0].axes[0]
    lines = ax.get_lines()  # per joint: its curve and its grid marks; then zone 0
    np.testing.assert_allclose(lines[0].get_ydata(), [0.75, 0.75, 0.75])
    np.testing.assert_allclose(lines[1].get_ydata(), [0.76])
    np.testing.assert_allclose(lines[2].get_ydata(), [1.0, 0.9, 0.8])
    np.testing.assert_allclose(lines[3].get_xdata(), [45.0])
    assert list(lines[4].get_ydata()) == [1.2, 1.2] and ax.get_ylim()[1] == 1.2 * 1.08
    assert [t.get_text() for t in ax.get_legend().get_texts()][:2] == ["J1 blocked (zone I)", "J2 blocked (zone II)"]


def test_reach_map_categories_and_errors(tmp_path, monkeypatch):
    shown = capture(monkeypatch)
    spec = sw.load_sweep(dict(sweep=dict(kind="reach_map", name="r"), reach_map=dict(joint=2, angle=0.5, resolution=5)))
    x = np.linspace(-2.4, 2.4, 5)
    cat = np.array([[0, 0, 0, 0, 0], [0, 1, 1, 2, 0], [0, 1, 1, 2, 0], [0, 2, 2, 2, 0], [0, 0, 0, 0, 0]])
    err = np.where(cat == 0, np.nan, np.where(cat == 2, 0.3, 0.0))
    (path,) = viz_sweep.sweep_figures(spec, dict(x=x, y=x, category=cat, optimal_error=err, joint=2, angle=0.5), tmp_path)
    assert path.name == "reach_map.png" and path.is_file()
    left, right = shown[0].axes[:2]
    shown_cat = np.asarray(left.get_images()[0].get_array(), float)
    np.testing.assert_array_equal(np.isnan(shown_cat), cat == 0)  # outside zone 0: blank
    np.testing.assert_array_equal(shown_cat[cat > 0], cat[cat > 0])
    np.testing.assert_array_equal(np.asarray(right.get_images()[0].get_array()) == 0.3, err == 0.3)
    assert "J2 blocked at 28.6 deg (0.5 rad)" in shown[0].get_suptitle()
