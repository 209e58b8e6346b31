"""The columns of a sweep's per-cell summaries (``cells.npz``, ``cells.csv``), which plots may
draw (``[[plot]] y``); docs/metrics.md describes each one."""

from __future__ import annotations

RECOVER_TOL = 5e-3  # m: a faulty run "recovers" when it ends this close to the target with no alarm


SUMMARY_COLUMNS = (
    "n",
    "faulty",
    "undetectable",
    "marginal",
    "n_detectable",
    "marginal_detection_rate",
    "detection_rate",
    "delay_mean_ms",
    "delay_sem_ms",
    "delay_p50_ms",
    "delay_p95_ms",
    "isolation_accuracy",
    "isolation_delay_mean_ms",
    "false_alarm_rate",
    "missed_rate",
    "final_tip_error_mean_m",
    "target_reachable_rate",
    "replanned_rate",
    "alarm_rate",
    "alarm_correct_rate",
    "recovered_rate",
    "optimal_error_mean_m",
    "excess_error_mean_m",
    "diagnosis_accuracy",
    "ambiguous_rate",
    "diagnosis_time_mean_ms",
)
