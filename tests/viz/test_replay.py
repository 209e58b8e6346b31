"""``jaxfdi.viz.replay.replay_figure``: a panel per joint with the residual, the statistic, the
threshold, the alarm from its first sample and the known fault."""

import numpy as np

from jaxfdi.viz.replay import replay_figure


def test_one_panel_per_joint_with_statistic_threshold_alarm_and_fault():
    t = np.arange(200) * 1e-3
    residual = np.stack([np.sin(t * 10), -np.linspace(0, 2, 200)], -1)
    stat = residual - 0.1
    alarm = np.zeros((200, 2), bool)
    alarm[120:, 1] = True
    fault = np.zeros((200, 2))
    fault[100:, 1] = 1.0
    fig = replay_figure(t, residual, stat, alarm, [0.5, 0.4], fault=fault, title="run 3", unit="V")
    top, bottom = fig.axes
    lines = bottom.get_lines()
    np.testing.assert_allclose(lines[0].get_ydata(), np.abs(residual[:, 1]))
    np.testing.assert_allclose(lines[1].get_ydata(), stat[:, 1])
    assert lines[2].get_ydata()[0] == 0.4  # the threshold h
    vertical = sorted(np.asarray(line.get_xdata())[0] for line in lines[3:])
    np.testing.assert_allclose(vertical, [0.1, 0.12])  # the fault's first sample, the first alarm
    assert len(bottom.collections) == 1 and not top.collections  # the alarm shaded on joint 2 only
    assert len(top.get_lines()) == 3 and top.get_ylabel() == "joint 1 (V)" and fig.get_suptitle() == "run 3"
    assert [t.get_text() for t in bottom.get_legend().get_texts()] == ["|r|", "s", "h", "alarm", "fault"]
