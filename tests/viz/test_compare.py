"""``jaxfdi.viz.compare.comparison_figure``: one delay / false-alarm curve per candidate, rates
below the floor drawn on it, the thresholds as given marked."""

import numpy as np

from jaxfdi.viz.compare import FA_FLOOR, comparison_figure


def test_one_curve_per_candidate_with_the_given_thresholds_marked():
    result = dict(
        config=dict(n_fault_free=40),
        candidates=dict(
            observer=dict(curve=dict(factor=[0.5, 1.0, 2.0], false_alarm_rate=[0.2, 0.0, 0.0], delay_ms=[10.0, 20.0, 40.0])),
            parity=dict(curve=dict(factor=[0.8, 1.1], false_alarm_rate=[0.05, 0.025], delay_ms=[30.0, 50.0])),
            none=dict(),  # no curve: left out
        ),
    )
    fig = comparison_figure(result, title="t")
    (ax,) = fig.axes
    lines = ax.get_lines()
    assert len(lines) == 4  # a curve and a marker per candidate with a curve
    np.testing.assert_allclose(lines[0].get_xdata(), [0.2, FA_FLOOR, FA_FLOOR])  # none seen: on the floor
    np.testing.assert_allclose(lines[0].get_ydata(), [10.0, 20.0, 40.0])
    np.testing.assert_allclose([lines[1].get_xdata()[0], lines[1].get_ydata()[0]], [FA_FLOOR, 20.0])  # factor 1
    np.testing.assert_allclose([lines[3].get_xdata()[0], lines[3].get_ydata()[0]], [0.025, 50.0])  # factor 1.1: the nearest to 1
    assert lines[1].get_color() == lines[0].get_color()
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["observer", "parity"]
    assert ax.get_xscale() == ax.get_yscale() == "log" and ax.get_title() == "t" and "40 runs" in ax.get_xlabel()


def test_a_zero_delay_keeps_a_linear_delay_axis_and_the_figure_draws(tmp_path):
    # a tiny batch whose faults all lie past its horizon: every mean delay 0, which a log axis refuses
    result = dict(config=dict(n_fault_free=8), candidates=dict(parity=dict(curve=dict(factor=[0.5, 1.0], false_alarm_rate=[0.0, 0.0], delay_ms=[0.0, 0.0]))))
    fig = comparison_figure(result)
    (ax,) = fig.axes
    assert ax.get_yscale() == "linear" and ax.get_xscale() == "log"
    fig.savefig(tmp_path / "c.png")  # drawing is where a log axis of zeros fails
    assert (tmp_path / "c.png").stat().st_size > 0
