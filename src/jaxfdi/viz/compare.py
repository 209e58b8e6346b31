"""The delay / false-alarm curves of residual generators side by side (``tuning.compare``)."""

from __future__ import annotations

import numpy as np

from jaxfdi.viz.figures import new_figure

FA_FLOOR = 1e-4  # false-alarm rates below this (none seen) are drawn on the axis' floor


def comparison_figure(result: dict, title: str = ""):
    """Mean isolation delay against the false-alarm rate per fault-free run, one curve per
    candidate as its thresholds scale (``delay_curve``); the shipped or calibrated thresholds
    (factor 1) marked. Rates below ``FA_FLOOR`` (none of the fault-free runs) sit on it."""
    fig, ax = new_figure(figsize=(7.0, 4.6))
    fig.set_layout_engine("constrained")
    n_free = int(result["config"]["n_fault_free"])
    positive = True  # every delay > 0, as a log axis needs (a tiny batch may isolate none, or have no fault within its horizon)
    for label, r in result["candidates"].items():
        curve = r.get("curve")
        if not curve:
            continue
        fa = np.maximum(np.asarray(curve["false_alarm_rate"]), FA_FLOOR)
        delay = np.asarray(curve["delay_ms"])
        positive &= bool(np.all(delay > 0))
        (line,) = ax.plot(fa, delay, marker=".", label=label)
        i = int(np.argmin(np.abs(np.log(np.asarray(curve["factor"])))))
        ax.plot(fa[i], delay[i], marker="o", markersize=8, markerfacecolor="none", color=line.get_color())
    ax.set_xscale("log")
    ax.set_yscale("log" if positive else "linear")
    ax.set_xlabel(f"false-alarm rate per fault-free run ({n_free} runs; {FA_FLOOR:g} = none seen)")
    ax.set_ylabel("mean isolation delay, ms (not isolated: to the end of the run)")
    ax.set_title(title or "Residual generators: delay against false alarms as the thresholds sweep (circles: h as given)", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return fig
