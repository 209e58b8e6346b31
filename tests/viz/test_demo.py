"""``jaxfdi.viz.demo``: the demo's figures from hand-made runs: each case's angles and corrective
controls with its alarms, and the delay histograms per fault matrix."""

import types

import numpy as np

from jaxfdi.viz import demo


def test_cases_show_angles_controls_alarms_and_onsets(tmp_path, monkeypatch):
    shown = {}
    save = demo.save_figure

    def spy(fig, path):
        shown["fig"] = fig
        return save(fig, path)

    monkeypatch.setattr(demo, "save_figure", spy)
    t = np.linspace(0, 1, 101)
    theta = np.stack([np.outer(t, [1.0, 2.0, 3.0]), np.outer(t, [0.5, 0.5, 0.5])])  # (2 cases, N, 3 joints)
    traj = types.SimpleNamespace(t=t, theta=theta, setpoint=theta + 0.01, x_c1=-theta)
    metrics = types.SimpleNamespace(alarm_time=np.array([[np.inf, 0.4, np.inf], [np.inf] * 3]))
    path = demo.plot_cases(traj, metrics, np.array([0.1, 0.2, 0.3]), ["J2", "none"], tmp_path / "cases.png", onsets=np.array([0.3, np.nan]))
    assert path.is_file()
    axes = np.asarray(shown["fig"].axes).reshape(2, 2)  # angles over x_c1, one column per case
    angle, ctrl = axes[0, 0], axes[1, 0]
    np.testing.assert_allclose(angle.get_lines()[1].get_ydata(), theta[0, :, 0])  # set point dotted, then the angle
    np.testing.assert_allclose(ctrl.get_lines()[0].get_ydata(), -theta[0, :, 0])
    vertical = [x[0] for x in (np.asarray(line.get_xdata()) for line in ctrl.get_lines()) if len(x) == 2 and x[0] == x[1]]
    assert sorted(vertical) == [0.3, 0.4]  # J2's alarm and the onset
    assert len(axes[1, 1].get_lines()) == 3  # a fault-free case: no alarm, no onset line
    assert [ax.get_title() for ax in axes[0]] == ["J2", "none"]


def test_delay_histograms_one_panel_per_fault_matrix(tmp_path, monkeypatch):
    shown = {}
    save = demo.save_figure

    def spy(fig, path):
        shown["fig"] = fig
        return save(fig, path)

    monkeypatch.setattr(demo, "save_figure", spy)
    delays = {"J1": np.array([10.0, 12.0, 15.0]), "J2": np.array([20.0]), "J3": np.array([])}
    assert demo.plot_delay_histograms(delays, tmp_path / "h.png").is_file()
    used = [ax for ax in shown["fig"].axes if ax.patches]
    assert len(used) == 2  # J3 had no detection: no panel
    assert sum(p.get_height() for p in used[0].patches) == 3 and sum(p.get_height() for p in used[1].patches) == 1
