"""``jaxfdi.sweep.summary``: the per-cell summaries of hand-made results (no simulation) against
numpy, cell by cell; the summaries of real runs are checked in ``test_runner``."""

import numpy as np
import pytest

from jaxfdi import io
from jaxfdi import sweep as sw
from sweep.cases import hand_results, spec_of


def test_rates_delays_and_percentiles_cell_by_cell():
    spec = spec_of()
    res = hand_results(spec)
    cells = sw.summarize_cells(spec, res)
    np.testing.assert_array_equal(cells["cell"], np.arange(4))
    for c in range(4):
        sel = res["cell"] == c
        detectable = sel & res["faulty"] & ~res["undetectable"] & ~res["marginal"]
        det = sel & res["detected"]
        d = 1e3 * res["detection_delay"][det].astype(np.float64)
        assert cells["n"][c] == 3 and cells["n_detectable"][c] == detectable.sum()
        assert cells["detection_rate"][c] == pytest.approx((res["detected"] & detectable).sum() / detectable.sum())
        assert cells["isolation_accuracy"][c] == pytest.approx((res["isolation_correct"] & detectable).sum() / detectable.sum())
        assert cells["delay_mean_ms"][c] == pytest.approx(d.mean(), rel=1e-12)
        assert cells["delay_sem_ms"][c] == pytest.approx(np.std(d, ddof=1) / np.sqrt(d.size), rel=1e-9) if d.size > 1 else np.isnan(cells["delay_sem_ms"][c])
        assert cells["delay_p95_ms"][c] == pytest.approx(np.percentile(d, 95), rel=1e-12)
        assert cells["false_alarm_rate"][c] == pytest.approx(res["false_alarm"][sel].mean())
        assert cells["final_tip_error_mean_m"][c] == pytest.approx(res["final_tip_error"][sel].mean(), rel=1e-12)
    # the grid values of each cell: fault axis first, onset second (C order)
    np.testing.assert_array_equal(cells["onset"], [0.02, 0.05, 0.02, 0.05])
    assert list(cells["fault_label"]) == ["J2", "J2", "J1", "J1"]


def test_supervisor_and_diagnosis_columns():
    spec = spec_of()
    res = hand_results(spec, supervisor=True, diagnosis=True)
    cells = sw.summarize_cells(spec, res)
    for c in range(4):
        sel = res["cell"] == c
        has = sel & np.isfinite(res["optimal_tip_error"])
        recovered = sel & res["faulty"] & ~res["alarm_unreachable"] & (res["final_tip_error"] <= sw.RECOVER_TOL)
        assert cells["replanned_rate"][c] == pytest.approx(res["replanned"][sel].mean())
        assert cells["recovered_rate"][c] == pytest.approx(recovered.sum() / sel.sum())
        assert cells["optimal_error_mean_m"][c] == pytest.approx(res["optimal_tip_error"][has].mean(), rel=1e-12)
        right = sel & res["diagnosis_correct"]
        assert cells["diagnosis_accuracy"][c] == pytest.approx(right.sum() / sel.sum())  # every run has a true fault here
        assert cells["ambiguous_rate"][c] == pytest.approx((res["diagnosis"][sel] == 9).mean())
        expected = 1e3 * res["diagnosis_time"][right].astype(np.float64).mean() if right.any() else np.nan
        np.testing.assert_allclose(cells["diagnosis_time_mean_ms"][c], expected, rtol=1e-12)


def test_merge_writes_the_tables_of_the_stored_chunks(tmp_path):
    spec = spec_of()
    res = hand_results(spec)
    out = tmp_path / "out"
    sw.store.prepare_out(spec, out, resume=False)
    for c in range(spec.n_chunks):
        _, first, stop = sw.chunk_rows(spec, c)
        sw.store.write_chunk(spec, out, c, {"index": np.arange(first, stop), **{k: v[first:stop] for k, v in res.items()}})
    done = sw.merge(spec, out, scenario_csv=True)
    assert done["files"] == ["results.npz", "cells.npz", "cells.csv", "results.csv"] and done["n_scenarios"] == 12
    with np.load(out / "cells.npz") as z:
        np.testing.assert_allclose(z["delay_mean_ms"], sw.summarize_cells(spec, res)["delay_mean_ms"])
    np.testing.assert_array_equal(io.load_csv(out / "results.csv")["index"].astype(int), np.arange(12))
