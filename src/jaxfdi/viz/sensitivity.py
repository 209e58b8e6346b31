"""Heatmaps of sensitivity and fault signature matrices (``jaxfdi.sensitivity``)."""

from __future__ import annotations

import numpy as np

from jaxfdi.viz.figures import new_figure

FLOOR = 1e-6  # the colour scale's lowest decade: structural zeros sit there


def plot_signature(ax, normalised, signature, residual_names, fault_names, *, title: str = "", floor: float = FLOOR):
    """One heatmap on ``ax``: ``log10`` of the normalised RMS sensitivities ``(n_res, n_faults)``
    (each fault column divided by its largest entry), every entry of the boolean
    ``signature`` marked with a dot. Returns the image (for a colour bar)."""
    normalised = np.asarray(normalised, np.float64)
    signature = np.asarray(signature, bool)
    shown = np.log10(np.maximum(normalised, floor))
    image = ax.imshow(shown, cmap="viridis", vmin=np.log10(floor), vmax=0.0, aspect="auto", interpolation="nearest")
    rows, cols = np.nonzero(signature)
    ax.scatter(cols, rows, marker="o", s=36, facecolors="white", edgecolors="black", linewidths=0.8)
    ax.set_xticks(range(len(fault_names)), labels=list(fault_names))
    ax.set_yticks(range(len(residual_names)), labels=list(residual_names))
    ax.set_xlabel("fault parameter")
    ax.set_ylabel("residual")
    if title:
        ax.set_title(title, fontsize=10)
    return image


def signature_figure(panels):
    """A figure of one heatmap per panel, side by side, with one colour bar.

    ``panels``: a list of dicts with ``normalised``, ``signature``, ``residual_names``,
    ``fault_names`` and ``title`` (e.g. the requested output set and the chosen one)."""
    n = len(panels)
    width = sum(1.6 + 0.55 * len(p["fault_names"]) for p in panels)
    fig, axes = new_figure(1, n, figsize=(max(5.0, width), 3.8), squeeze=False)
    fig.set_layout_engine("constrained")
    image = None
    for ax, p in zip(axes[0], panels):
        image = plot_signature(ax, p["normalised"], p["signature"], p["residual_names"], p["fault_names"], title=p.get("title", ""))
    bar = fig.colorbar(image, ax=list(axes[0]), shrink=0.9)
    bar.set_label("log10 RMS sensitivity / column max")
    fig.suptitle("Fault signatures (dots: the residual responds to the fault)", fontsize=10)
    return fig
