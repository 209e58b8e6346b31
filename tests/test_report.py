"""``jaxfdi.report``: the outcome rows per fault matrix count faulty, isolated and late false
alarms."""

import numpy as np


def test_outcome_rows_count_faulty_isolated_and_late_false_alarms():
    from types import SimpleNamespace

    from jaxfdi import io, report

    inf, nan = np.inf, np.nan
    fault = np.array([[0, 0, 1]] * 4 + [[0, 0, 0]])
    m = SimpleNamespace(
        faulty=np.array([1, 1, 1, 0, 0], bool),
        detected=np.array([1, 1, 1, 0, 0], bool),
        isolation_correct=np.array([1, 0, 0, 0, 0], bool),
        false_alarm=np.array([0, 1, 1, 0, 0], bool),
        alarm=np.array([[0, 0, 1], [0, 1, 1], [1, 0, 1], [0, 0, 0], [0, 0, 0]], bool),
        # run 1: J2 alarms after the J3 alarm (after the re-plan); run 2: J1 alarms first
        alarm_time=np.array([[inf, inf, 0.5], [inf, 0.9, 0.5], [0.4, inf, 0.5], [inf] * 3, [inf] * 3]),
        excess_error=np.array([0.0, 0.1, 0.1, nan, nan]),
        alarm_unreachable=np.zeros(5, bool),
        alarm_correct=np.ones(5, bool),
        recovery_time=np.array([0.3, 0.3, 0.3, nan, nan]),
        joint_motion=np.ones((5, 3)),
    )
    (row,) = report.outcome_by_fault(m, fault)
    assert (row["fault"], row["n_faulty"], row["n_isolated"], row["false_alarms"], row["false_alarms_after_replan"]) == ("J3", 3, 1, 2, 1)
    assert report.outcome_totals([row, row])["false_alarms"] == 4
    assert io.jsonable({"a": [nan, 1.0, inf, np.float32(2)]}) == {"a": [None, 1.0, None, 2.0]}


def test_summary_rows_and_the_confusion_matrix_count_by_hand():
    from types import SimpleNamespace

    from jaxfdi import report
    from jaxfdi.core.diagnosis import class_names, code_of

    nan = np.nan
    # J1 blocked four times (one undetectable, one detected late), J2 blocked once, two fault-free runs (one false alarm)
    fault = np.array([[1, 0, 0]] * 4 + [[0, 1, 0]] + [[0, 0, 0]] * 2, float)
    m = SimpleNamespace(
        faulty=np.array([1, 1, 1, 1, 1, 0, 0], bool),
        undetectable=np.array([0, 0, 0, 1, 0, 0, 0], bool),
        marginal=np.zeros(7, bool),
        excited=np.array([[1, 0, 0], [1, 0, 0], [1, 0, 0], [0, 0, 0], [0, 1, 0], [0, 0, 0], [0, 0, 0]], bool),
        detected=np.array([1, 1, 0, 0, 1, 0, 1], bool),
        detection_delay=np.array([0.01, 0.03, nan, nan, 0.02, nan, nan]),
        isolation_correct=np.array([1, 0, 0, 0, 1, 0, 0], bool),
        isolation_delay=np.array([0.02, nan, nan, nan, 0.04, nan, nan]),
        false_alarm=np.array([0, 1, 0, 0, 0, 0, 1], bool),
        missed=np.array([0, 0, 1, 0, 0, 0, 0], bool),
    )
    rows = {r["fault"]: r for r in report.summary_by_fault(m, fault)}
    assert set(rows) == {"none", "J1", "J2"} and [rows[k]["n"] for k in ("none", "J1", "J2")] == [2, 4, 1]
    j1 = rows["J1"]
    assert j1["undetectable"] == 1 and j1["detection_rate"] == 2 / 3 and j1["isolation_accuracy"] == 1 / 3  # over the 3 excited runs
    assert j1["delay_mean_ms"] == 20.0 and j1["false_alarm_rate"] == 0.25
    assert rows["none"]["false_alarm_rate"] == 0.5
    names = class_names(3)
    truth = np.array([code_of(c, 3) for c in ("A1", "A1", "A2", "E3", "none", "none")])
    diag = np.array([code_of(c, 3) for c in ("A1", "ambiguous", "A2", "A3", "none", "A1")])
    got_names, counts = report.confusion_matrix(SimpleNamespace(true_class=truth, diagnosis=diag), 3)
    assert got_names == names and counts.sum() == 6
    want = np.zeros((len(names), len(names)), int)
    for t, d in zip(truth, diag):
        want[t, d] += 1
    np.testing.assert_array_equal(counts, want)
    text = report.format_confusion(SimpleNamespace(true_class=truth, diagnosis=diag), 3)
    lines = {line.split()[0]: line.split() for line in text.splitlines()[2:]}
    assert list(lines) == ["none", "A1", "A2", "E3"] and lines["A1"][-1] == "50.0%" and lines["A2"][-1] == "100.0%"
    assert "G" not in text.splitlines()[0].split()  # a class that never occurs is left out


def test_kind_rows_count_by_hand():
    from types import SimpleNamespace

    from jaxfdi import report

    inf, nan = np.inf, np.nan
    kinds = np.array(["encoder", "encoder", "clearing", "none"])
    m = SimpleNamespace(
        final_tip_error=np.array([2e-4, 3e-3, 1e-4, 5e-5]),
        excess_error=np.array([2e-4, 3e-3, 1e-4, 5e-5]),
        diagnosis_time=np.array([0.52, 0.61, 0.9, inf]),
        diagnosis_correct=np.array([1, 0, 1, 1], bool),
        replanned=np.array([0, 1, 1, 0], bool),
        encoder_replaced=np.array([[0, 1, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0]], bool),
        releases=np.array([0, 0, 1, 0]),
        alarm_unreachable=np.zeros(4, bool),
    )
    rows = {r["kind"]: r for r in report.outcome_by_kind(m, kinds, np.array([0.5, 0.6, 0.6, inf]))}
    assert list(rows) == ["encoder", "clearing", "none"]  # in order of appearance
    enc = rows["encoder"]
    assert (enc["n"], enc["diagnosis_ok"], enc["locked"], enc["replaced"], enc["target_ok"]) == (2, 0.5, 0.5, 0.5, 0.5)
    assert np.isclose(enc["decided_ms"], 15.0)  # median of 20 and 10 ms
    assert rows["clearing"]["released"] == 1.0 and np.isclose(rows["clearing"]["decided_ms"], 300.0)
    assert np.isnan(rows["none"]["decided_ms"]) and nan != rows["none"]["error_p50_mm"]
    assert "fault kind" in report.format_table(list(rows.values()), report.KIND_COLUMNS)
