"""Per-cell summaries of a finished sweep and the merge into results and cell tables."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from jaxfdi import io
from jaxfdi.core.diagnosis import code_of
from jaxfdi.sweep.chunks import put_column
from jaxfdi.sweep.columns import RECOVER_TOL
from jaxfdi.sweep.spec import SweepSpec
from jaxfdi.sweep.store import load_results


def cell_table(spec: SweepSpec) -> dict:
    """Per-cell grid values: ``cell`` (n_cells,), and per axis its value index and value
    columns (vectors as ``name_1..J``) and a ``_label`` column."""
    sizes = [len(f.values) for f in spec.axes]
    cells = np.arange(spec.n_cells)
    C = spec.n_scenario_cells
    sc_sizes = [len(f.values) for f in spec.scenario_axes]
    pa_sizes = [len(f.values) for f in spec.param_axes]
    p, c = np.divmod(cells, C)
    idx = list(np.unravel_index(c, sc_sizes)) if sc_sizes else []
    idx += list(np.unravel_index(p, pa_sizes)) if pa_sizes else []
    table = dict(cell=cells)
    for f, i in zip(spec.axes, idx):
        prefix = f.name if f.section == "scenario" else f"params_{f.name}"
        v = f.values[i]
        put_column(table, prefix, v if f.per_joint else v[:, 0])
        table[f"{prefix}_label"] = np.asarray([f.label(k) for k in i])
        table[f"{prefix}_index"] = np.asarray(i)
    del sizes
    return table


def summarize_cells(spec: SweepSpec, res: dict) -> dict:
    """Per-cell summaries (vectorised over all scenarios with ``bincount``).

    Columns (besides the grid values of :func:`cell_table`): ``n``; ``faulty`` and
    ``undetectable`` and ``marginal`` counts (``Metrics``), ``marginal_detection_rate``;
    ``n_detectable``; ``detection_rate`` and ``isolation_accuracy`` over the detectable (excited) faulty scenarios; ``delay_mean_ms``, ``delay_sem_ms`` (its standard error), ``delay_p50_ms``, ``delay_p95_ms`` of
    the detected ones; ``isolation_delay_mean_ms``; ``false_alarm_rate`` and
    ``missed_rate`` over all scenarios of the cell; ``final_tip_error_mean_m``;
    ``diagnosis_accuracy`` over the runs with a true fault (``true_class`` not ``none``),
    ``ambiguous_rate`` over all runs, ``diagnosis_time_mean_ms`` over the correctly
    diagnosed runs with a true fault. ``nan`` where a rate has no scenario to count.
    """
    n_cells = spec.n_cells
    cell = res["cell"]
    cnt = lambda mask: np.bincount(cell, weights=mask.astype(np.float64), minlength=n_cells)  # noqa: E731
    with np.errstate(invalid="ignore", divide="ignore"):
        n = cnt(np.ones_like(cell, bool))
        faulty = res["faulty"].astype(bool)
        und = res["undetectable"].astype(bool)
        marg = res["marginal"].astype(bool)
        detectable = faulty & ~und & ~marg
        det = res["detected"].astype(bool)
        n_detectable = cnt(detectable)
        delay = np.where(det, res["detection_delay"].astype(np.float64), 0.0) * 1e3
        n_det = cnt(det)
        delay_mean = np.bincount(cell, weights=delay, minlength=n_cells) / n_det
        iso = res["isolation_correct"].astype(bool)
        table = cell_table(spec)
        table.update(
            n=n.astype(np.int64),
            faulty=cnt(faulty).astype(np.int64),
            undetectable=cnt(faulty & und).astype(np.int64),
            marginal=cnt(faulty & marg).astype(np.int64),
            marginal_detection_rate=cnt(det & marg) / cnt(faulty & marg),
            detection_rate=cnt(det & detectable) / n_detectable,
            n_detectable=n_detectable.astype(np.int64),
            delay_mean_ms=delay_mean,
            # standard error of the mean delay: deviations from each cell's mean (two passes, no cancellation)
            delay_sem_ms=np.sqrt(np.bincount(cell, weights=np.where(det, delay - delay_mean[cell], 0.0) ** 2, minlength=n_cells) / (n_det - 1) / n_det),
            isolation_accuracy=cnt(iso & detectable) / n_detectable,
            isolation_delay_mean_ms=np.bincount(cell, weights=np.where(iso, res["isolation_delay"].astype(np.float64), 0.0) * 1e3, minlength=n_cells)
            / cnt(iso),
            false_alarm_rate=cnt(res["false_alarm"].astype(bool)) / n,
            missed_rate=cnt(res["missed"].astype(bool)) / n,
            final_tip_error_mean_m=np.bincount(cell, weights=res["final_tip_error"].astype(np.float64), minlength=n_cells) / n,
            target_reachable_rate=cnt(res["target_reachable"].astype(bool)) / n if "target_reachable" in res else np.ones(n_cells),
        )
        if "alarm_unreachable" in res:
            table.update(supervisor_summary(res, cnt, n, faulty))
        if "diagnosis" in res:
            table.update(diagnosis_summary(res, cnt, n, spec.arm.n_joints))
    table["delay_p50_ms"], table["delay_p95_ms"] = delay_percentiles(cell, delay, det, n_cells, (50, 95))
    return table


def supervisor_summary(res: dict, cnt: Callable, n: np.ndarray, faulty: np.ndarray) -> dict:
    """The supervisor's per-cell columns (runs with ``[supervisor]``): re-plan, alarm and
    alarm-correct rates, the recovered share of the faulty runs (within ``RECOVER_TOL`` m and
    no alarm), the mean optimal and excess tip errors in m; ``cnt(mask)`` counts per cell."""
    n_cells = len(n)
    cell = res["cell"]
    alarm = res["alarm_unreachable"].astype(bool)
    recovered = faulty & ~alarm & (res["final_tip_error"] <= RECOVER_TOL)
    opt = res["optimal_tip_error"]
    has = np.isfinite(opt)
    return dict(
        replanned_rate=cnt(res["replanned"].astype(bool)) / n,
        alarm_rate=cnt(alarm) / n,
        alarm_correct_rate=cnt(res["alarm_correct"].astype(bool) & has) / cnt(has),
        recovered_rate=cnt(recovered) / cnt(faulty),
        optimal_error_mean_m=np.bincount(cell, weights=np.where(has, opt, 0.0), minlength=n_cells) / cnt(has),
        excess_error_mean_m=np.bincount(cell, weights=np.where(has, res["excess_error"], 0.0), minlength=n_cells) / cnt(has),
    )


def diagnosis_summary(res: dict, cnt: Callable, n: np.ndarray, n_joints: int) -> dict:
    """The diagnosis's per-cell columns: accuracy over the runs with a true fault, the
    ambiguous share of all runs, the mean time of the correct diagnoses in ms."""
    has_fault = res["true_class"] != 0
    right = res["diagnosis_correct"].astype(bool) & has_fault
    return dict(
        diagnosis_accuracy=cnt(right) / cnt(has_fault),
        ambiguous_rate=cnt(res["diagnosis"] == code_of("ambiguous", n_joints)) / n,
        diagnosis_time_mean_ms=np.bincount(res["cell"], weights=np.where(right, res["diagnosis_time"].astype(np.float64), 0.0) * 1e3, minlength=len(n))
        / cnt(right),
    )


def delay_percentiles(cell: np.ndarray, delay: np.ndarray, det: np.ndarray, n_cells: int, qs: tuple) -> tuple:
    """Per-cell percentiles ``qs`` (each (n_cells,), nan for a cell with no detection) of the
    delays (ms) of the detected runs ``det``, sorting once by (cell, delay)."""
    order = np.lexsort((delay, cell))
    sel = order[det[order]]
    cs, ds = cell[sel], delay[sel]
    bounds = np.searchsorted(cs, np.arange(n_cells + 1))
    out = tuple(np.full(n_cells, np.nan) for _ in qs)
    for q, arr in zip(qs, out):
        for k in np.flatnonzero(np.diff(bounds) > 0):
            arr[k] = np.percentile(ds[bounds[k] : bounds[k + 1]], q)
    return out


def merge(spec: SweepSpec, out, *, scenario_csv: bool | None = None, plot: Callable | None = None) -> dict:
    """Merges the chunk files into ``results.npz`` (+ ``results.csv``), per-cell
    ``cells.npz``/``cells.csv`` and the figures (``plot(spec, cells, out)``, when given and
    the spec asks for plots: ``jaxfdi.viz.sweep_figures`` draws them). Returns ``{"results": ..., "cells": ...}``
    paths and timing ``merge_s``."""
    t0 = time.perf_counter()
    out = Path(out)
    res = load_results(spec, out)
    cells = summarize_cells(spec, res)
    io.save_npz(out / "results.npz", **res)
    io.save_npz(out / "cells.npz", **cells)
    io.save_csv(out / "cells.csv", cells)
    written = ["results.npz", "cells.npz", "cells.csv"]
    if spec.outputs["scenario_csv"] if scenario_csv is None else scenario_csv:
        io.save_csv(out / "results.csv", res)
        written.append("results.csv")
    t_data = time.perf_counter() - t0
    if plot is not None and spec.outputs["plots"]:
        written += [p.name for p in plot(spec, cells, out)]
    io.save_json(out / "done.json", dict(config_hash=spec.config_hash, n_scenarios=spec.n_scenarios, files=written, merge_s=time.perf_counter() - t0))
    return dict(files=written, merge_data_s=t_data, merge_s=time.perf_counter() - t0, n_scenarios=len(res["index"]))
