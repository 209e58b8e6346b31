"""Figures of simulated runs: signals of a few cases, delay histograms, tip paths."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxfdi.kinematics.zones import border_samples
from jaxfdi.viz.figures import JOINT_COLOURS, new_figure, save_figure


def plot_cases(traj, metrics, threshold, titles, path, onsets=None) -> Path:
    """Joint angles in rad (top row) and corrective controls ``x_c1`` in V (bottom row), one
    column per case, against time in s.

    Args:
      traj: ``Trajectory`` with a leading axis of C cases.
      metrics: ``Metrics`` of the same C cases (alarm times are marked).
      threshold: (J,) alarm threshold in V (drawn as dashed lines).
      titles: C column titles.
      onsets: (C,) fault onset times in s (drawn as a grey line), optional.
    """
    t = np.asarray(traj.t)
    n_cases = len(titles)
    cols = min(4, n_cases)  # a grid: each case is an angle panel over its x_c1 panel
    groups = -(-n_cases // cols)
    fig, axes = new_figure(2 * groups, cols, figsize=(3.4 * cols, 2.6 * 2 * groups), sharex=True, squeeze=False)
    alarm_time = np.asarray(metrics.alarm_time)
    for c in range(groups * cols):
        top, bottom = axes[2 * (c // cols), c % cols], axes[2 * (c // cols) + 1, c % cols]
        if c >= n_cases:
            top.axis("off")
            bottom.axis("off")
            continue
        for j in range(np.shape(traj.theta)[-1]):
            col = JOINT_COLOURS[j % len(JOINT_COLOURS)]
            top.plot(t, np.asarray(traj.setpoint)[c, :, j], color=col, lw=0.8, ls=":")
            top.plot(t, np.asarray(traj.theta)[c, :, j], color=col, lw=1.2, label=f"J{j + 1}")
            bottom.plot(t, np.asarray(traj.x_c1)[c, :, j], color=col, lw=1.0)
            if np.isfinite(alarm_time[c, j]):
                bottom.axvline(alarm_time[c, j], color=col, lw=0.9, ls="--")
        h = float(np.max(threshold))
        bottom.axhspan(-h, h, color="0.9", zorder=0)
        if onsets is not None and np.isfinite(onsets[c]):  # nan for a fault-free case: no line
            for ax in (top, bottom):
                ax.axvline(onsets[c], color="0.35", lw=1.0)
        top.set_title(titles[c], fontsize=9)
        if c // cols == groups - 1 or c + cols >= n_cases:
            bottom.set_xlabel("time (s)")
        if c % cols == 0:
            top.set_ylabel("joint angle (rad)")
            bottom.set_ylabel("corrective control $x_{c1}$ (V)")
    axes[0, 0].legend(fontsize=8, loc="best")  # once: the joint colours are the same everywhere
    fig.suptitle(
        "One case per fault matrix. Angles: solid real, dotted set point. $x_{c1}$: shaded |x| < h (alarm level h + a e).\n"
        "Grey line: fault onset (none when fault-free); dashed: alarm of the joint of that colour",
        fontsize=10,
    )
    fig.tight_layout()
    return save_figure(fig, path)


def plot_delay_histograms(rows_delays: dict, path) -> Path:
    """Histograms of detection delays (ms), one panel per fault matrix label."""
    labels = [k for k, v in rows_delays.items() if len(v)]
    if not labels:
        labels = list(rows_delays)
    cols = min(4, max(1, len(labels)))
    rows = int(np.ceil(len(labels) / cols))
    fig, axes = new_figure(rows, cols, figsize=(3.2 * cols, 2.6 * rows), squeeze=False, sharex=True)
    finite = [np.asarray(v) for v in rows_delays.values() if len(v)]
    top = max(float(np.percentile(np.concatenate(finite), 99.5)), 1.0) if finite else 1.0
    bins = np.linspace(0, top, 40)
    for ax, label in zip(axes.flat, labels):
        d = np.asarray(rows_delays[label])
        ax.hist(np.clip(d, 0, top), bins=bins, color="tab:blue")
        ax.set_title(f"{label}  (n={d.size}, mean {d.mean():.0f} ms)" if d.size else f"{label} (none)", fontsize=9)
        ax.set_xlabel("detection delay (ms)")
    for ax in list(axes.flat)[len(labels) :]:
        ax.axis("off")
    fig.tight_layout()
    return save_figure(fig, path)


def plot_tip_paths(arm, traj, targets, locks, titles, path) -> Path:
    """Tip paths of supervised runs over the fault zone of their (true) lock.

    Args:
      traj: ``Trajectory`` of C cases; targets: (C, 2) target tips in m;
      locks: C ``Lock`` values (true blocked joints and blocking positions);
      titles: C panel titles.
    """

    n = len(titles)
    cols = min(3, n)
    rows = int(np.ceil(n / cols))
    fig, axes = new_figure(rows, cols, figsize=(4.2 * cols, 4.0 * rows), squeeze=False)
    tip = np.asarray(traj.tip)
    for c, ax in enumerate(axes.flat):
        if c >= n:
            ax.axis("off")
            continue
        pts, on, _ = border_samples(arm, locks[c], n_samples=97)
        pts, on = np.asarray(pts), np.asarray(on)
        for a in range(pts.shape[0]):
            seg = np.where(on[a][:, None], pts[a], np.nan)
            ax.plot(seg[:, 0], seg[:, 1], color="0.55", lw=1.0, label="border of the fault zone" if a == 0 else None)
        ax.plot(tip[c, :, 0], tip[c, :, 1], color="tab:blue", lw=1.4, label="tip path")
        ax.plot(*tip[c, 0], "o", color="tab:blue", ms=5, label="start")
        ax.plot(*tip[c, -1], "s", color="tab:green", ms=6, label="end")
        ax.plot(*targets[c], "x", color="tab:red", ms=9, mew=2, label="target")
        ax.set_title(titles[c], fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        if c == 0:
            ax.legend(fontsize=7, loc="lower left")
    fig.suptitle("Supervised runs: the tip path and the border of the true fault zone (grey: the reachable set lies inside it)", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_tip_comparison(before, after, targets, titles, path, labels=("before", "after")) -> Path:
    """Tip paths of the same runs under two supervisors, one panel per run.

    Args:
      before, after: ``Trajectory`` of C runs each (the same runs).
      targets: (C, 2) target tips in m; titles: C panel titles; labels: the two curves' names.
    """
    n = len(titles)
    fig, axes = new_figure(1, n, figsize=(4.0 * n, 4.0), squeeze=False)
    for c, ax in enumerate(axes.flat):
        for traj, label, colour in ((before, labels[0], "tab:red"), (after, labels[1], "tab:blue")):
            tip = np.asarray(traj.tip)[c]
            ax.plot(tip[:, 0], tip[:, 1], color=colour, lw=1.3, label=label)
            ax.plot(*tip[-1], "s", color=colour, ms=5)
        ax.plot(*np.asarray(before.tip)[c, 0], "o", color="0.3", ms=5, label="start")
        ax.plot(*targets[c], "x", color="k", ms=9, mew=2, label="target")
        ax.set_title(titles[c], fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        if c == 0:
            ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    return save_figure(fig, path)
