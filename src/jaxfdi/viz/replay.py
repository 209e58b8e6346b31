"""The figure of one replayed recording (``jaxfdi.data.replay``): per joint its residual, the
detection statistic against the threshold, the alarm and the known fault."""

from __future__ import annotations

import numpy as np

from jaxfdi.viz.figures import JOINT_COLOURS, new_figure


def replay_figure(t, residual, stat, alarm, threshold, *, fault=None, title: str = "", unit: str = "V"):
    """One panel per joint against time in s: ``|r|`` of the residual (thin), the statistic ``s``
    (the residual less its adaptive part, bold), the threshold ``h`` (dashed), the samples in
    alarm (shaded) and the first alarm (a vertical line in the joint's colour); where the
    recording has fault labels, the first faulty sample of the joint (a grey line).

    Args:
      t: (N,) s; residual, stat: (N, J) in ``unit``; alarm: (N, J) bool; threshold: (J,)
        ``unit``; fault: (N, J) known fault levels in [0, 1], or None.
    Returns:
      the ``matplotlib.figure.Figure``.
    """
    t, residual, stat, alarm = (np.asarray(x) for x in (t, residual, stat, alarm))
    threshold = np.broadcast_to(np.asarray(threshold, np.float64), residual.shape[-1:])
    n_joints = residual.shape[-1]
    fig, axes = new_figure(n_joints, 1, figsize=(8.0, 1.9 * n_joints + 0.8), sharex=True, squeeze=False)
    for j in range(n_joints):
        ax, col = axes[j, 0], JOINT_COLOURS[j % len(JOINT_COLOURS)]
        ax.plot(t, np.abs(residual[:, j]), color=col, lw=0.6, alpha=0.5, label="|r|")
        ax.plot(t, stat[:, j], color=col, lw=1.2, label="s")
        ax.axhline(threshold[j], color="0.2", lw=0.9, ls="--", label="h")
        if alarm[:, j].any():
            ax.fill_between(t, 0, 1, where=alarm[:, j], color=col, alpha=0.15, transform=ax.get_xaxis_transform(), label="alarm")
            ax.axvline(t[int(np.argmax(alarm[:, j]))], color=col, lw=1.0)
        if fault is not None and np.any(np.asarray(fault)[:, j] > 0):
            ax.axvline(t[int(np.argmax(np.asarray(fault)[:, j] > 0))], color="0.35", lw=1.0, label="fault")
        ax.set_ylabel(f"joint {j + 1} ({unit})")
        ax.legend(fontsize=7, loc="upper left", ncol=5)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(title or "Replayed recording: residual |r|, statistic s against the threshold h, alarms shaded", fontsize=10)
    fig.tight_layout()
    return fig
