"""Tables of FDI outcomes per fault matrix (the DAMADICS / DX-benchmark vocabulary)."""

from __future__ import annotations

import numpy as np

from jaxfdi.core.diagnosis import class_names
from jaxfdi.core.faults import fault_code, fault_label


def _rate(mask, where):
    n = int(np.sum(where))
    return float(np.sum(mask & where) / n) if n else float("nan")


def summary_by_fault(metrics, fault) -> list[dict]:
    """One row per fault matrix present in the batch.

    Args:
      metrics: batched ``Metrics`` (numpy-convertible fields with leading axis B).
      fault: (B, J) fault vectors of the scenarios.
    Returns:
      rows with ``fault`` (label), ``n``, ``undetectable`` and ``marginal`` (counts, see
      ``Metrics``), ``detection_rate`` and ``isolation_accuracy`` (over the detectable, i.e.
      excited, faulty scenarios), ``delay_mean_ms``,
      ``delay_p95_ms`` (detection delay of detected scenarios), ``isolation_delay_mean_ms``,
      ``false_alarm_rate`` (over all scenarios of the row), ``missed``.
    """
    m = {k: np.asarray(v) for k, v in vars(metrics).items()}
    fault = np.asarray(fault)
    codes = fault_code(fault)
    rows = []
    for code in np.unique(codes):
        sel = codes == code
        faulty = m["faulty"] & sel
        detectable = sel & m["excited"].any(-1)
        delays = m["detection_delay"][sel & m["detected"]] * 1e3
        iso = m["isolation_delay"][sel & m["isolation_correct"]] * 1e3
        rows.append(
            dict(
                fault=fault_label(fault[np.argmax(sel)]),
                n=int(sel.sum()),
                undetectable=int((faulty & m["undetectable"]).sum()),
                marginal=int((faulty & m["marginal"]).sum()),
                detection_rate=_rate(m["detected"], detectable),
                delay_mean_ms=float(delays.mean()) if delays.size else float("nan"),
                delay_p95_ms=float(np.percentile(delays, 95)) if delays.size else float("nan"),
                isolation_accuracy=_rate(m["isolation_correct"], detectable),
                isolation_delay_mean_ms=float(iso.mean()) if iso.size else float("nan"),
                false_alarm_rate=float(m["false_alarm"][sel].mean()),
                missed=int((m["missed"] & sel).sum()),
            )
        )
    return rows


COLUMNS = (
    ("fault", "fault", "{}"),
    ("n", "n", "{:d}"),
    ("undetectable", "undetect.", "{:d}"),
    ("marginal", "marginal", "{:d}"),
    ("detection_rate", "detected", "{:.1%}"),
    ("delay_mean_ms", "delay ms", "{:.1f}"),
    ("delay_p95_ms", "p95 ms", "{:.1f}"),
    ("isolation_accuracy", "isolated", "{:.1%}"),
    ("false_alarm_rate", "false al.", "{:.2%}"),
    ("missed", "missed", "{:d}"),
)


def format_table(rows: list[dict], columns=COLUMNS) -> str:
    """Plain-text table; ``nan`` shows as ``-``."""

    def cell(fmt, value):
        if isinstance(value, float) and np.isnan(value):
            return "-"
        return fmt.format(value)

    header = [title for _, title, _ in columns]
    body = [[cell(fmt, row[key]) for key, _, fmt in columns] for row in rows]
    widths = [max(len(h), *(len(r[i]) for r in body)) for i, h in enumerate(header)]
    line = lambda cells: "  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(cells, widths)))  # noqa: E731
    return "\n".join([line(header), line(["-" * w for w in widths])] + [line(r) for r in body])


def outcome_by_fault(metrics, fault, plain_metrics=None, tol: float = 1e-3) -> list[dict]:
    """Supervisor outcomes per fault matrix, over the scenarios whose fault was detected and
    isolated correctly (``n_isolated``).

    Rows: ``n_faulty`` (runs of the fault matrix whose onset falls inside the horizon),
    ``n_isolated`` (of them, detected and correctly isolated: the denominator of every
    outcome column below), ``false_alarms`` (faulty runs with ``Metrics.false_alarm``),
    ``false_alarms_after_replan`` (of them, runs where a healthy joint alarmed later than the
    first alarm, i.e. after the supervisor had re-planned on it),
    ``excess_ok`` (share with final error at most ``tol`` m above the optimal one),
    ``excess_p50_mm``, ``excess_p99_mm``, ``alarm_rate``, ``alarm_correct`` (alarm raised exactly
    when the target is truly unreachable), ``recovery_mean_s`` (onset to end of the re-planned
    move), ``motion_mean_rad`` (total joint travel), and, with ``plain_metrics`` from the same
    batch with the supervisor off, ``plain_error_p50_mm`` (the cost of doing nothing).
    """
    m = {k: np.asarray(v) for k, v in vars(metrics).items()}
    p = None if plain_metrics is None else {k: np.asarray(v) for k, v in vars(plain_metrics).items()}
    fault = np.asarray(fault)
    codes = fault_code(fault)
    late = late_healthy_alarm(metrics, fault)
    rows = []
    for code in np.unique(codes):
        if code == 0:
            continue
        faulty = (codes == code) & m["faulty"]
        sel = faulty & m["detected"] & m["isolation_correct"]
        ex = m["excess_error"][sel]
        row = dict(
            fault=fault_label(fault[np.argmax(codes == code)]),
            n_faulty=int(faulty.sum()),
            n_isolated=int(sel.sum()),
            false_alarms=int((faulty & m["false_alarm"]).sum()),
            false_alarms_after_replan=int((faulty & m["false_alarm"] & late).sum()),
            excess_ok=float(np.mean(ex <= tol)) if ex.size else float("nan"),
            excess_p50_mm=float(np.percentile(ex, 50) * 1e3) if ex.size else float("nan"),
            excess_p99_mm=float(np.percentile(ex, 99) * 1e3) if ex.size else float("nan"),
            alarm_rate=float(m["alarm_unreachable"][sel].mean()) if ex.size else float("nan"),
            alarm_correct=float(m["alarm_correct"][sel].mean()) if ex.size else float("nan"),
            recovery_mean_s=float(np.nanmean(m["recovery_time"][sel])) if np.any(np.isfinite(m["recovery_time"][sel])) else float("nan"),
            motion_mean_rad=float(m["joint_motion"][sel].sum(-1).mean()) if ex.size else float("nan"),
        )
        if p is not None:
            row["plain_error_p50_mm"] = float(np.percentile(p["final_tip_error"][sel], 50) * 1e3) if ex.size else float("nan")
        rows.append(row)
    return rows


def late_healthy_alarm(metrics, fault) -> np.ndarray:
    """(B,) a healthy joint (``k = 0``) is in alarm with an alarm time later than the run's
    first alarm: with the supervisor on, a false alarm raised after the re-plan that the
    first isolation started."""
    alarm = np.asarray(metrics.alarm, bool)
    when = np.where(alarm, np.asarray(metrics.alarm_time, np.float64), np.inf)
    first = when.min(axis=-1, keepdims=True)
    healthy = np.asarray(fault) == 0
    return np.any(healthy & alarm & np.isfinite(when) & (when > first), axis=-1)


def outcome_totals(rows: list[dict]) -> dict:
    """Sums of the count columns of ``outcome_by_fault`` rows."""
    keys = ("n_faulty", "n_isolated", "false_alarms", "false_alarms_after_replan")
    return {k: int(sum(r[k] for r in rows)) for k in keys}


def horizon_notes(metrics, fault, onset, horizon_s: float) -> list[str]:
    """Why a fault matrix's row is empty or thin: one line per non-zero fault matrix with
    scenarios whose onset is not inside the horizon (``Metrics.faulty`` False), which no
    detector can see and which are left out of the detection and isolation rates."""
    fault = np.asarray(fault)
    codes = fault_code(fault)
    faulty = np.asarray(metrics.faulty, bool)
    onset = np.broadcast_to(np.asarray(onset, np.float64), codes.shape)
    notes = []
    for code in np.unique(codes):
        sel = codes == code
        if code == 0 or not np.any(sel & ~faulty):
            continue
        label = fault_label(fault[np.argmax(sel)])
        span = onset[sel]
        span = span[np.isfinite(span)]
        onsets = f"onsets {span.min():.2f}-{span.max():.2f} s" if span.size else "no onset"
        n_out, n = int(np.sum(sel & ~faulty)), int(np.sum(sel))
        if n_out == n:
            notes.append(f"{label}: no onset inside the {horizon_s:.2f} s horizon ({onsets}): nothing to detect")
        else:
            notes.append(f"{label}: {n_out} of {n} onsets after the {horizon_s:.2f} s horizon ({onsets}): left out of the rates")
    return notes


OUTCOME_COLUMNS = (
    ("fault", "fault", "{}"),
    ("n_faulty", "faulty", "{:d}"),
    ("n_isolated", "isolated", "{:d}"),
    ("false_alarms", "false alarms", "{:d}"),
    ("excess_ok", "excess<=1mm", "{:.1%}"),
    ("excess_p50_mm", "excess p50 mm", "{:.3f}"),
    ("excess_p99_mm", "p99 mm", "{:.2f}"),
    ("alarm_rate", "alarm", "{:.1%}"),
    ("alarm_correct", "alarm right", "{:.1%}"),
    ("recovery_mean_s", "recovery s", "{:.2f}"),
    ("motion_mean_rad", "motion rad", "{:.2f}"),
    ("plain_error_p50_mm", "no-supervisor error p50 mm", "{:.0f}"),
)


def confusion_matrix(metrics, n_joints: int) -> tuple[tuple, np.ndarray]:
    """Counts of true class (rows) against diagnosis (columns) over ``class_names(J)``:
    ``(names, counts (C, C) int)``."""
    names = class_names(n_joints)
    truth = np.asarray(metrics.true_class).reshape(-1)
    diag = np.asarray(metrics.diagnosis).reshape(-1)
    counts = np.zeros((len(names), len(names)), np.int64)
    np.add.at(counts, (truth, diag), 1)
    return names, counts


def format_confusion(metrics, n_joints: int, drop_empty: bool = True) -> str:
    """The confusion matrix as text: one row per true class present (columns: the diagnosis),
    with the row's accuracy; classes that never occur as truth or diagnosis are left out."""
    names, counts = confusion_matrix(metrics, n_joints)
    keep = np.flatnonzero(counts.sum(0) + counts.sum(1)) if drop_empty else np.arange(len(names))
    rows = [i for i in keep if counts[i].sum()]
    width = max(6, *(len(names[i]) for i in keep))
    head = "true \\ diagnosed".ljust(17) + "".join(names[j].rjust(width + 1) for j in keep) + "   correct"
    lines = [head, "-" * len(head)]
    for i in rows:
        n = counts[i].sum()
        lines.append(names[i].ljust(17) + "".join(str(counts[i, j]).rjust(width + 1) for j in keep) + f"{counts[i, i] / n:10.1%}")
    return "\n".join(lines)


def outcome_by_kind(metrics, kinds, onset, tol: float = 1e-3) -> list[dict]:
    """The closed loop's table: one row per fault kind (``jaxfdi.sim.scenarios.mixed_faults``)
    of a supervised batch, over all its runs.

    ``kinds`` (B,) the kind of each run, ``onset`` (B,) s its fault's start (``inf``:
    none). Rows: ``kind``, ``n``, ``diagnosis_ok`` (share with ``diagnosis_correct``),
    ``decided_ms`` (median onset to diagnosis, where decided), ``locked`` (share re-planned),
    ``replaced`` (an encoder replaced by its virtual encoder), ``released`` (a lock released),
    ``alarm`` (the alarm "can't reach" raised), ``target_ok`` (final error at most ``tol`` m),
    ``best_ok`` (at most ``tol`` above the optimal error, the best reachable point),
    ``error_p50_mm`` and ``error_p95_mm`` (final error)."""
    m = {k: np.asarray(v) for k, v in vars(metrics).items()}
    kinds, onset = np.asarray(kinds), np.asarray(onset, np.float64)
    rows = []
    for kind in dict.fromkeys(kinds):  # in order of appearance
        sel = kinds == kind
        err = m["final_tip_error"][sel]
        when, start = m["diagnosis_time"][sel], onset[sel]
        both = np.isfinite(when) & np.isfinite(start)
        decided = when[both] - start[both]
        rows.append(
            dict(
                kind=str(kind),
                n=int(sel.sum()),
                diagnosis_ok=float(m["diagnosis_correct"][sel].mean()),
                decided_ms=float(np.median(decided) * 1e3) if decided.size else float("nan"),
                locked=float(m["replanned"][sel].mean()),
                replaced=float(m["encoder_replaced"][sel].any(-1).mean()),
                released=float((m["releases"][sel] > 0).mean()),
                alarm=float(m["alarm_unreachable"][sel].mean()),
                target_ok=float(np.mean(err <= tol)),
                best_ok=float(np.mean(m["excess_error"][sel] <= tol)),
                error_p50_mm=float(np.percentile(err, 50) * 1e3),
                error_p95_mm=float(np.percentile(err, 95) * 1e3),
            )
        )
    return rows


KIND_COLUMNS = (
    ("kind", "fault kind", "{}"),
    ("n", "n", "{:d}"),
    ("diagnosis_ok", "diagnosed", "{:.1%}"),
    ("decided_ms", "decided ms", "{:.0f}"),
    ("locked", "re-planned", "{:.1%}"),
    ("replaced", "enc. repl.", "{:.1%}"),
    ("released", "released", "{:.1%}"),
    ("alarm", "alarm", "{:.1%}"),
    ("target_ok", "<=1mm target", "{:.1%}"),
    ("best_ok", "<=1mm best", "{:.1%}"),
    ("error_p50_mm", "p50 mm", "{:.2f}"),
    ("error_p95_mm", "p95 mm", "{:.2f}"),
)
