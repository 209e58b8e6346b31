"""docs/metrics.md names every metric jaxfdi reports, and no other (a documentation test).

The metrics are read from the code: the fields of ``FdiOutcome`` and ``SupervisorOutcome``,
the keys of the demo's column tables (``report.COLUMNS``, ``report.OUTCOME_COLUMNS``), the
sweep's ``SUMMARY_COLUMNS``, and the keys the report and tuning functions actually return on a
small batch of hand-made run outcomes (``summarize`` and ``outcome`` on fixed detector states;
no simulation). Each table of the page lists its metrics as a `code` span in its first column.
"""

from __future__ import annotations

import dataclasses
import re
import sys
import types
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxfdi
from jaxfdi import report, sweep, tuning
from jaxfdi.core.detection import FdiOutcome, detector_init, summarize
from jaxfdi.sim.records import Metrics
from jaxfdi.sim.supervisor import SupervisorOutcome, initial_plan, outcome

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "experiments"))
import coupled_tuning  # noqa: E402  (the study's row columns)

ROOT = Path(__file__).resolve().parents[2]
DOC = (ROOT / "docs" / "metrics.md").read_text()
CODE_SPANS = set(re.findall(r"`([^`\n]+)`", DOC))


def field_names(cls) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)]


def column_keys(columns) -> list[str]:
    """The row keys of a ``report`` column table: ``(key, title, format)`` triples."""
    return [key for key, _, _ in columns]


def one_run(fault, onset_step: int, alarm_step, n_steps: int = 100) -> Metrics:
    """The ``Metrics`` of one run with fixed detector outcomes (a few eager array operations)."""
    n_joints = len(fault)
    params = jaxfdi.default_params()
    det = dataclasses.replace(detector_init(n_joints, n_steps, jnp.float64), alarm_step=jnp.asarray(alarm_step, jnp.int32))
    fault = jnp.asarray(fault, jnp.float64)
    onset = jnp.asarray(onset_step, jnp.int32)
    fdi = summarize(
        faulty_joint=(fault > 0) & (onset < n_steps),
        onset_step=jnp.full(n_joints, onset),
        settings=params.detector,
        det=det,
        signature=jnp.where(fault > 0, 1.0, -jnp.inf),
        noise_peak=jnp.zeros(n_joints),
        theta_block=jnp.full(n_joints, 0.5),
        khat_num=jnp.ones(n_joints),
        khat_den=jnp.ones(n_joints),
        peak_healthy=jnp.zeros(n_joints),
        dt=params.dt,
        n_steps=n_steps,
    )
    zeros = jnp.zeros(n_joints)
    plan = initial_plan(types.SimpleNamespace(theta_start=zeros, theta_goal=zeros + 0.5, move_start=0.1, move_duration=1.0))
    sup = outcome(
        plan,
        final_theta=zeros,
        final_tip=jnp.zeros(2),
        goal_tip=jnp.ones(2),
        optimal_error=jnp.asarray(0.0),
        onset_time=onset_step * params.dt,
        motion=zeros + 0.1,
        replaced=jnp.zeros(n_joints, bool),
        replace_time=jnp.asarray(jnp.nan),
        releases=jnp.asarray(0),
        release_time=jnp.asarray(jnp.nan),
    )
    return Metrics.combine(fdi, sup)


@pytest.fixture(scope="module")
def produced() -> dict[str, set[str]]:
    """The keys each reporting function returns, on a batch with a fault-free run, a detected
    and isolated J1 fault, a J1 fault with no alarm and a J2 fault isolated late."""
    n = 100
    runs = [([0, 0, 0], n, [n, n, n]), ([1, 0, 0], 40, [50, n, n]), ([1, 0, 0], 40, [n, n, n]), ([0, 1, 0], 40, [n, 70, n])]
    fault = np.asarray([r[0] for r in runs], np.float64)
    metrics = jax.tree_util.tree_map(lambda *x: np.stack([np.asarray(v) for v in x]), *(one_run(*r, n_steps=n) for r in runs))
    summary = report.summary_by_fault(metrics, fault)
    outcomes = report.outcome_by_fault(metrics, fault, plain_metrics=metrics)
    return dict(
        summary_by_fault=set(summary[0]),
        outcome_by_fault=set(outcomes[0]),
        outcome_totals=set(report.outcome_totals(outcomes)),
        hard_statistics=set(tuning.hard_statistics(metrics, metrics)),
    )


def table_rows(text: str) -> list[list[str]]:
    """Body rows of the markdown tables in ``text``, as cells (header and separator rows dropped)."""
    lines = [line.strip() for line in text.splitlines()]
    is_rule = lambda line: re.fullmatch(r"\|[\s:|-]+\|", line) is not None  # noqa: E731
    rows = []
    for i, line in enumerate(lines):
        if not line.startswith("|") or is_rule(line):
            continue
        if i + 1 < len(lines) and is_rule(lines[i + 1]):
            continue  # the header row
        rows.append([cell.strip() for cell in re.split(r"(?<!\\)\|", line.strip("|"))])
    return rows


def first_column_names(text: str) -> list[str]:
    """The metric each table row defines: the one `code` span of its first cell."""
    names = []
    for cells in table_rows(text):
        spans = re.findall(r"`([^`]+)`", cells[0])
        assert len(spans) == 1, f"a table row of docs/metrics.md must name exactly one metric in its first column: {cells}"
        names.append(spans[0])
    return names


def sections() -> dict[str, str]:
    """``## `` heading -> its text up to the next ``## `` heading."""
    parts = re.split(r"^## (.+)$", DOC, flags=re.MULTILINE)
    return {parts[i].strip(): parts[i + 1] for i in range(1, len(parts), 2)}


def documented_sets(produced) -> dict[str, set[str]]:
    """The section of the page (a piece of its heading) -> the metrics its table must list."""
    return {
        "`FdiOutcome`": set(field_names(FdiOutcome)),
        "`SupervisorOutcome`": set(field_names(SupervisorOutcome)),
        "`summary_by_fault`": produced["summary_by_fault"],
        "`outcome_by_fault`": produced["outcome_by_fault"],
        "`SUMMARY_COLUMNS`": set(sweep.SUMMARY_COLUMNS),
        "`hard_statistics`": produced["hard_statistics"] | {"hard_score"},
        "`compare_generators`": set(tuning.compare.COMPARE_COLUMNS),
        "`experiments/coupled_tuning.py`": set(coupled_tuning.ROW_COLUMNS),
    }


def test_metrics_is_the_two_outcomes_together():
    assert field_names(Metrics) == field_names(FdiOutcome) + field_names(SupervisorOutcome)


def test_the_printed_columns_are_keys_the_report_produces(produced):
    assert set(column_keys(report.COLUMNS)) <= produced["summary_by_fault"]
    assert set(column_keys(report.OUTCOME_COLUMNS)) <= produced["outcome_by_fault"]
    assert produced["outcome_totals"] <= produced["outcome_by_fault"]


def test_every_metric_appears_as_a_code_span(produced):
    required = (
        field_names(FdiOutcome)
        + field_names(SupervisorOutcome)
        + column_keys(report.COLUMNS)
        + column_keys(report.OUTCOME_COLUMNS)
        + list(sweep.SUMMARY_COLUMNS)
        + sorted(set().union(*produced.values()))
        + ["with_optimal_error", "late_healthy_alarm", "outcome_totals", "horizon_notes", "hard_score"]
    )
    missing = [name for name in required if name not in CODE_SPANS]
    assert missing == [], f"not in docs/metrics.md as `code`: {missing}"


def test_the_tables_name_no_metric_that_does_not_exist(produced):
    known = set().union(*documented_sets(produced).values())
    named = first_column_names(DOC)
    assert len(named) > 60, named
    unknown = sorted(set(named) - known)
    assert unknown == [], f"docs/metrics.md defines metrics jaxfdi does not report: {unknown}"


def test_each_table_lists_exactly_its_metrics(produced):
    found = sections()
    for heading_part, expected in documented_sets(produced).items():
        heads = [h for h in found if heading_part in h]
        assert len(heads) == 1, f"one section of docs/metrics.md must have {heading_part} in its heading, got {heads}"
        named = first_column_names(found[heads[0]])
        assert len(named) == len(set(named)), f"{heads[0]}: a metric is listed twice: {named}"
        assert set(named) == expected, f"{heads[0]}: missing {sorted(expected - set(named))}, unknown {sorted(set(named) - expected)}"
    tabled = {h for h, text in found.items() if table_rows(text)}
    owned = {h for h in found for part in documented_sets(produced) if part in h}
    assert tabled <= owned, f"tables in sections this test does not check: {sorted(tabled - owned)}"


@pytest.mark.parametrize("heading_part, columns", [("`summary_by_fault`", report.COLUMNS), ("`outcome_by_fault`", report.OUTCOME_COLUMNS)])
def test_demo_tables_show_the_printed_titles(heading_part, columns):
    text = next(t for h, t in sections().items() if heading_part in h)
    titles = {key: title for key, title, _ in columns}
    for cells in table_rows(text):
        key = re.findall(r"`([^`]+)`", cells[0])[0]
        assert cells[1] == titles.get(key, "(not printed)"), f"{key}: printed as {titles.get(key, '(not printed)')!r}, the page says {cells[1]!r}"


def test_the_paper_is_cited_by_title():
    title = "Ivanescu, Vinatoru and Iancu, *Fault Detection of the Actuator Blocking — Experimental Results in Robot Control Structures*"
    assert title in " ".join(DOC.split())
