"""``jaxfdi.sweep.columns.SUMMARY_COLUMNS``: exactly the per-cell columns ``summarize_cells``
writes beside the grid values, for a sweep with the supervisor and the diagnosis."""

import numpy as np

from jaxfdi import sweep as sw
from jaxfdi.sweep.columns import RECOVER_TOL, SUMMARY_COLUMNS
from sweep.cases import hand_results, spec_of


def test_the_summary_columns_are_what_the_summaries_write():
    spec = spec_of()
    cells = sw.summarize_cells(spec, hand_results(spec, supervisor=True, diagnosis=True))
    grid = set(sw.cell_table(spec))
    assert set(cells) - grid == set(SUMMARY_COLUMNS) and len(set(SUMMARY_COLUMNS)) == len(SUMMARY_COLUMNS)
    assert sw.SUMMARY_COLUMNS is SUMMARY_COLUMNS and 0 < RECOVER_TOL < 0.05
    for col in SUMMARY_COLUMNS:
        assert np.shape(cells[col]) == (spec.n_cells,), col
