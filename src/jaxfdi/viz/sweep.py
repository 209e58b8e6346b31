"""Figures of finished sweeps: lines and heatmaps of cell summaries, zone areas, reach maps."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxfdi.sweep import RECOVER_TOL, SweepSpec, factor_rule
from jaxfdi.viz.figures import new_figure, save_figure

YLABELS = {
    "delay_mean_ms": "mean detection delay (ms)",
    "delay_p50_ms": "median detection delay (ms)",
    "delay_p95_ms": "p95 detection delay (ms)",
    "detection_rate": "detection rate",
    "isolation_accuracy": "isolation accuracy",
    "false_alarm_rate": "false-alarm rate",
    "missed_rate": "missed-detection rate",
    "final_tip_error_mean_m": "mean final tip error (m)",
    "isolation_delay_mean_ms": "mean isolation delay (ms)",
    "n": "scenarios",
    "faulty": "faulty scenarios",
    "undetectable": "undetectable scenarios",
    "marginal": "marginal scenarios (signature within the noise of h)",
    "marginal_detection_rate": "detection rate of the marginal scenarios",
    "recovered_rate": f"recovered (< {RECOVER_TOL * 1e3:g} mm, no alarm)",
    "alarm_rate": 'alarm "can\'t reach" rate',
    "excess_error_mean_m": "mean excess error (m)",
    "optimal_error_mean_m": "mean optimal error (m)",
    "replanned_rate": "re-planned rate",
    "alarm_correct_rate": "alarm correct rate",
    "target_reachable_rate": "target in zone 0",
}


def _axis_info(spec, key):
    f = spec.factors[key]
    prefix = f.name if f.section == "scenario" else f"params_{f.name}"
    numeric = not f.per_joint
    vals = f.values[:, 0] if numeric else np.arange(len(f.values))
    labels = [f.label(i) for i in range(len(f.values))]
    unit = factor_rule(f.section, f.name).unit
    return prefix, vals, labels, f"{key}" + (f" ({unit})" if unit else ""), numeric


def _mean_over(cells, keys_idx, col):
    """Mean of ``col`` over cells sharing the grid indices ``keys_idx`` (dict prefix->index)."""
    sel = np.ones(len(cells["cell"]), bool)
    for prefix, i in keys_idx.items():
        sel &= cells[f"{prefix}_index"] == i
    v = cells[col][sel]
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else float("nan")


# rate column -> the column that counts its denominator (the runs it is a share of)
RATE_DENOMINATORS = dict(detection_rate="n_detectable", isolation_accuracy="n_detectable", false_alarm_rate="n", missed_rate="n")


def _band(cells, keys_idx, col, value):
    """95 % band of a plotted point: mean delay +- 1.96 standard errors (the cells' errors
    combined for their mean), or a Wilson interval for a rate over its pooled denominator;
    None for columns without one (or an empty cell)."""
    sel = np.ones(len(cells["cell"]), bool)
    for prefix, i in keys_idx.items():
        sel &= cells[f"{prefix}_index"] == i
    if not np.isfinite(value):
        return None
    if col == "delay_mean_ms" and "delay_sem_ms" in cells:
        sem = np.asarray(cells["delay_sem_ms"], np.float64)[sel]
        sem = sem[np.isfinite(sem)]
        if not sem.size:
            return None
        half = 1.96 * np.sqrt(np.sum(sem**2)) / sem.size
        return value - half, value + half
    if col in RATE_DENOMINATORS and RATE_DENOMINATORS[col] in cells:
        n = float(np.sum(np.asarray(cells[RATE_DENOMINATORS[col]], np.float64)[sel]))
        if n <= 0:
            return None
        z = 1.96
        centre = (value + z * z / (2 * n)) / (1 + z * z / n)
        half = z * np.sqrt(value * (1 - value) / n + z * z / (4 * n * n)) / (1 + z * z / n)
        return centre - half, centre + half
    return None


def plot_sweep(spec: SweepSpec, cells: dict, out) -> list:
    """The ``[[plot]]`` figures of a simulate sweep from its per-cell table; where a plot
    leaves grid axes unused, each point is the mean over them. Returns the PNG paths.

    Panels: one row per ``y`` column and one column per facet value (with no facet, the ``y``
    columns side by side)."""
    paths = []
    for p in spec.plots:
        facets = [(None, None)]
        if p["facet"]:
            fp, _, fl, _, _ = _axis_info(spec, p["facet"])
            facets = [(fp, i) for i in range(len(fl))]
        nr, nc = len(p["y"]), len(facets)
        flat = nc == 1
        if flat:
            nr, nc = 1, nr
        line = p["kind"] == "line"
        size = (4.2 * nc + 1.0, 3.2 * nr + 0.8) if line else (4.8 * nc + 0.8, 3.6 * nr + 0.6)
        fig, axes = new_figure(nr, nc, figsize=size, squeeze=False, **(dict(sharex=True) if line else {}))
        for r, col in enumerate(p["y"]):
            for c, (fp_, fi) in enumerate(facets):
                ax = axes[0, r] if flat else axes[r, c]
                fixed = {fp_: fi} if fp_ else {}
                if line:
                    _line_panel(ax, spec, cells, p, col, fixed, ylabel=c == 0 or flat, xlabel=flat or r == nr - 1)
                else:
                    _heatmap_panel(fig, ax, spec, cells, p, col, fixed)
                if fp_ and (r == 0 or not line):
                    ax.set_title(f"{p['facet']} = {_axis_info(spec, p['facet'])[2][fi]}", fontsize=10)
        if line and p["group"]:
            axes[0, 0].legend(title=p["group"], fontsize=8, title_fontsize=8, loc="best")
        note = "; shaded: 95 % intervals (delays: +-1.96 standard errors; rates: Wilson)" if line else ""
        fig.suptitle((p["title"] or f"{spec.name}: {spec.n_scenarios} scenarios, {spec.samples} per cell") + note, fontsize=11)
        paths.append(save_figure(fig, Path(out) / p["file"]))
    return paths


def _line_panel(ax, spec, cells, p, col, fixed, ylabel: bool, xlabel: bool) -> None:
    """``col`` against the x axis, one line per group value, the facet fixed."""
    xp, xv, xl, xname, xnum = _axis_info(spec, p["x"])
    groups = [(None, None, None)]
    if p["group"]:
        gp, _, gl, _, _ = _axis_info(spec, p["group"])
        groups = [(gp, i, gl[i]) for i in range(len(gl))]
    for gp_, gi, glabel in groups:
        keys = [{xp: xi, **({gp_: gi} if gp_ else {}), **fixed} for xi in range(len(xv))]
        ys = [_mean_over(cells, k, col) for k in keys]
        (line,) = ax.plot(xv, ys, marker="o", ms=3, lw=1.2, label=glabel)
        band = [_band(cells, k, col, y) for k, y in zip(keys, ys)]
        if xnum and any(b is not None for b in band):
            lo, hi = (np.array([np.nan if b is None else b[i] for b in band]) for i in (0, 1))
            ax.fill_between(xv, lo, hi, color=line.get_color(), alpha=0.18, lw=0)
    if not xnum:
        ax.set_xticks(xv, xl, rotation=30)
    if p["logx"]:
        ax.set_xscale("log")
    if p["logy"]:
        ax.set_yscale("log")
    ax.grid(alpha=0.3)
    if col.endswith(("_rate", "_accuracy")) and not p["logy"]:
        ax.set_ylim(-0.03, 1.03)
    if ylabel:
        ax.set_ylabel(YLABELS.get(col, col))
    if xlabel:
        ax.set_xlabel(xname)


def _cell_edges(v) -> np.ndarray:
    """Edges of cells centred on the grid values ``v``."""
    v = np.asarray(v, float)
    if len(v) == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    return np.concatenate([[v[0] - (v[1] - v[0]) / 2], (v[1:] + v[:-1]) / 2, [v[-1] + (v[-1] - v[-2]) / 2]])


def _heatmap_panel(fig, ax, spec, cells, p, col, fixed) -> None:
    """``col`` over x (horizontal) and group (vertical), the facet fixed; cells whose target
    lies outside zone 0 are blank."""
    xp, xv, xl, xname, xnum = _axis_info(spec, p["x"])
    gp, gv, gl, gname, gnum = _axis_info(spec, p["group"])
    z = np.full((len(gv), len(xv)), np.nan)
    for gi in range(len(gv)):
        for xi in range(len(xv)):
            key = {xp: xi, gp: gi, **fixed}
            z[gi, xi] = _mean_over(cells, key, col)
            if "target_reachable_rate" in cells and _mean_over(cells, key, "target_reachable_rate") == 0:
                z[gi, xi] = np.nan  # target outside zone 0: no valid target
    if xnum and gnum:
        im = ax.pcolormesh(_cell_edges(xv), _cell_edges(gv), z, shading="flat", cmap="viridis")
        if spec.factors[p["x"]].name == "target_x" and spec.factors[p["group"]].name == "target_y":
            ax.set_aspect("equal")
            ax.plot(0, 0, "k^", ms=6)
    else:
        im = ax.pcolormesh(np.arange(len(xv) + 1) - 0.5, np.arange(len(gv) + 1) - 0.5, z, shading="flat", cmap="viridis")
        step_x, step_g = max(1, len(xv) // 8), max(1, len(gv) // 8)
        ax.set_xticks(np.arange(len(xv))[::step_x], xl[::step_x], rotation=30)
        ax.set_yticks(np.arange(len(gv))[::step_g], gl[::step_g])
    ax.set_xlabel(xname)
    ax.set_ylabel(gname)
    fig.colorbar(im, ax=ax, label=YLABELS.get(col, col))


def plot_zone_areas(table, free, p, out) -> Path:
    fig, ax = new_figure(figsize=(6.4, 4.2))
    for j in np.unique(table["joint"]):
        sel = table["joint"] == j
        (line,) = ax.plot(table["angle_deg"][sel], table["area_m2"][sel], lw=1.6, label=f"J{j} blocked (zone {'I' * j if j < 4 else j})")
        g = sel & np.isfinite(table["grid_area_m2"])
        ax.plot(table["angle_deg"][g], table["grid_area_m2"][g], "x", color=line.get_color(), ms=7)
    ax.axhline(free, color="0.3", ls="--", lw=1, label=f"zone 0 (no fault): {free:.3f} m$^2$")
    ax.set_xlabel("blocking angle $\\theta_{i0}$ (deg)")
    ax.set_ylabel("area of the fault zone (m$^2$)")
    ax.set_ylim(0, free * 1.08)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    ax.set_title(p.get("title") or "Fault-zone area vs blocking angle (exact, Green's theorem on the border arcs; x: grid count)", fontsize=9)
    return save_figure(fig, Path(out) / p["file"])


def plot_reach_map(spec, m, p, out) -> Path:
    from matplotlib.colors import ListedColormap  # noqa: PLC0415 (imported by drawing: jaxfdi.viz.figures)

    fig, axes = new_figure(1, 2, figsize=(11.0, 4.6))
    ext = (m["x"][0], m["x"][-1], m["y"][0], m["y"][-1])
    cat = np.where(m["category"] == 0, np.nan, m["category"]).astype(float)
    axes[0].imshow(cat, origin="lower", extent=ext, cmap=ListedColormap(["tab:green", "tab:red"]), vmin=0.5, vmax=2.5, interpolation="nearest")
    axes[0].set_title('green: target reachable with the joint blocked (re-plan, recovers)\nred: alarm "can\'t reach the final position"', fontsize=9)
    im = axes[1].imshow(m["optimal_error"], origin="lower", extent=ext, cmap="magma_r", interpolation="nearest")
    fig.colorbar(im, ax=axes[1], label="least achievable final error (m) = excess-free optimum")
    axes[1].set_title("exact distance to the nearest reachable point", fontsize=9)
    for ax in axes:
        ax.set_xlabel("target x (m)")
        ax.set_ylabel("target y (m)")
        ax.set_aspect("equal")
        ax.plot(0, 0, "k^", ms=6)
    fig.suptitle(
        p.get("title")
        or f"KINEMATIC PREDICTION (exact is_reachable / nearest_reachable, not simulated): J{m['joint']} blocked at "
        f"{np.degrees(m['angle']):.1f} deg ({m['angle']:g} rad); simulated: sweeps/supervisor_map.toml",
        fontsize=10,
    )
    inside = np.argwhere(m["category"] > 0)
    if inside.size:
        (r0, c0), (r1, c1) = inside.min(0), inside.max(0)
        pad = 2 * (m["x"][1] - m["x"][0])
        for ax in axes:
            ax.set_xlim(m["x"][c0] - pad, m["x"][c1] + pad)
            ax.set_ylim(min(m["y"][r0] - pad, -pad), m["y"][r1] + pad)
    return save_figure(fig, Path(out) / p["file"])


def sweep_figures(spec, result, out) -> list[Path]:
    """Every figure of a finished sweep. ``result``: the cells of ``merge`` (simulate), the
    ``table`` and ``zone0_area_m2`` of ``run_zone_area``, or the map of ``reach_map``."""
    if spec.kind == "simulate":
        return plot_sweep(spec, result, out)
    default = {"zone_area": "zone_areas.png", "reach_map": "reach_map.png"}[spec.kind]
    plots = spec.plots or (dict(kind=spec.kind, file=default, title=""),)
    if spec.kind == "zone_area":
        return [plot_zone_areas(result["table"], result["zone0_area_m2"], p, out) for p in plots]
    return [plot_reach_map(spec, result, p, out) for p in plots]
