"""Figures with matplotlib's object API (``matplotlib.figure.Figure``), not pyplot: no
global backend, nothing registered with a GUI, works without a screen.
"""

from __future__ import annotations

from pathlib import Path

JOINT_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")


def new_figure(nrows: int = 1, ncols: int = 1, **subplots_kw):
    """``(figure, axes)`` like ``pyplot.subplots`` (``figsize`` goes to the figure)."""
    from matplotlib.figure import Figure  # noqa: PLC0415 (half a second to import: drawing pays it, not the command line's start)

    fig = Figure(figsize=subplots_kw.pop("figsize", None))
    return fig, fig.subplots(nrows, ncols, **subplots_kw)


def save_figure(fig, path, dpi: int = 110) -> Path:
    """Writes ``fig`` atomically (temp file, then rename) and returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    fig.savefig(tmp, dpi=dpi, bbox_inches="tight")
    tmp.replace(path)
    return path
