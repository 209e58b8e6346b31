"""Tables of FDI outcomes per fault matrix (the DAMADICS / DX-benchmark vocabulary)."""

from __future__ import annotations

import numpy as np

from .faults import fault_code, fault_label


def _rate(mask, where):
    n = int(np.sum(where))
    return float(np.sum(mask & where) / n) if n else float("nan")


def summary_by_fault(metrics, fault) -> list[dict]:
    """One row per fault matrix present in the batch.

    Args:
      metrics: batched ``Metrics`` (numpy-convertible fields with leading axis B).
      fault: (B, J) fault vectors of the scenarios.
    Returns:
      rows with ``fault`` (label), ``n``, ``undetectable`` (count), ``detection_rate`` and
      ``isolation_accuracy`` (over detectable faulty scenarios), ``delay_mean_ms``,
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
        detectable = faulty & ~m["undetectable"]
        delays = m["detection_delay"][sel & m["detected"]] * 1e3
        iso = m["isolation_delay"][sel & m["isolation_correct"]] * 1e3
        rows.append(
            dict(
                fault=fault_label(fault[np.argmax(sel)]),
                n=int(sel.sum()),
                undetectable=int((faulty & m["undetectable"]).sum()),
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

    Rows: ``excess_ok`` (share with final error at most ``tol`` m above the optimal one),
    ``excess_p50_mm``, ``excess_p99_mm``, ``alarm_rate``, ``alarm_correct`` (alarm raised exactly
    when the target is truly unreachable), ``recovery_mean_s`` (onset to end of the re-planned
    move), ``motion_mean_rad`` (total joint travel), and, with ``plain_metrics`` from the same
    batch with the supervisor off, ``plain_error_p50_mm`` (the cost of doing nothing).
    """
    m = {k: np.asarray(v) for k, v in vars(metrics).items()}
    p = None if plain_metrics is None else {k: np.asarray(v) for k, v in vars(plain_metrics).items()}
    fault = np.asarray(fault)
    codes = fault_code(fault)
    rows = []
    for code in np.unique(codes):
        if code == 0:
            continue
        sel = (codes == code) & m["detected"] & m["isolation_correct"]
        ex = m["excess_error"][sel]
        row = dict(
            fault=fault_label(fault[np.argmax(codes == code)]),
            n_isolated=int(sel.sum()),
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


OUTCOME_COLUMNS = (
    ("fault", "fault", "{}"),
    ("n_isolated", "isolated", "{:d}"),
    ("excess_ok", "excess<=1mm", "{:.1%}"),
    ("excess_p50_mm", "excess p50 mm", "{:.3f}"),
    ("excess_p99_mm", "p99 mm", "{:.2f}"),
    ("alarm_rate", "alarm", "{:.1%}"),
    ("alarm_correct", "alarm right", "{:.1%}"),
    ("recovery_mean_s", "recovery s", "{:.2f}"),
    ("motion_mean_rad", "motion rad", "{:.2f}"),
    ("plain_error_p50_mm", "no-supervisor error p50 mm", "{:.0f}"),
)
