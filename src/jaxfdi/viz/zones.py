"""The reachable zone of a lock drawn on a grid, with its border arcs."""

from __future__ import annotations

import numpy as np

from jaxfdi.kinematics.reach import is_reachable
from jaxfdi.kinematics.zones import border_arc_indices, border_samples
from jaxfdi.viz.figures import new_figure


def plot_zone(arm, lock, ax=None, color="tab:blue", label=None, grid: int = 240, show_arcs: bool = True, fill: bool = True, extent=None):
    """Draws the reachable set of the tip (exact membership on a grid) and its border arcs.

    Returns the figure. ``extent = (xmin, xmax, ymin, ymax)`` in m (default: the arm's reach).
    """

    if ax is None:
        fig, ax = new_figure(figsize=(6, 6))
    else:
        fig = ax.figure
    r = arm.reach
    x0, x1, y0, y1 = extent if extent is not None else (-0.6 * r, 1.05 * r, -0.6 * r, 1.05 * r)
    if fill:
        from matplotlib.colors import to_rgba  # noqa: PLC0415 (imported by drawing: jaxfdi.viz.figures)

        xs = np.linspace(x0, x1, grid)
        ys = np.linspace(y0, y1, grid)
        X, Y = np.meshgrid(xs, ys)
        inside = np.asarray(is_reachable(arm, lock, np.stack([X, Y], -1)))
        rgba = np.zeros(inside.shape + (4,))
        rgba[inside] = to_rgba(color, 0.28)
        ax.imshow(rgba, origin="lower", extent=(x0, x1, y0, y1), interpolation="nearest")
    if show_arcs:
        pts, on, arcs = border_samples(arm, lock, n_samples=129)
        pts, on = np.asarray(pts), np.asarray(on)
        first = True
        for a in border_arc_indices(arcs, on):
            if float(arcs.radius[a]) == 0.0:
                ax.plot(pts[a, 0, 0], pts[a, 0, 1], "o", color=color, ms=5, label=label if first else None)
                first = False
                continue
            seg = np.where(on[a][:, None], pts[a], np.nan)  # only the pieces that are border
            ax.plot(seg[:, 0], seg[:, 1], color=color, lw=2, label=label if first else None)
            first = False
    ax.plot([0], [0], "k^", ms=8)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(alpha=0.3)
    return fig
