"""``jaxfdi.batching``: fixed-size chunks equal one call and report progress; padding repeats
the last row."""

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import jaxfdi
from jaxfdi.batching import map_chunks, pad_batch, pad_to, take_rows


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 40), size=st.integers(1, 16))
def test_map_chunks_equals_one_call_and_reports_progress(n, size):
    x = np.arange(n * 3, dtype=np.float64).reshape(n, 3)
    tree = dict(a=x, b=np.arange(n))
    calls, shapes = [], []

    def fn(chunk):
        shapes.append(chunk["a"].shape)
        return dict(s=chunk["a"].sum(-1) + chunk["b"], t=2 * chunk["a"])

    out = map_chunks(fn, tree, size, progress=lambda done, total, info: calls.append((done, total)))
    np.testing.assert_array_equal(out["s"], x.sum(-1) + np.arange(n))
    np.testing.assert_array_equal(out["t"], 2 * x)
    assert set(shapes) == {(size, 3)}  # one shape: one compilation
    assert calls == [(min(lo + size, n), n) for lo in range(0, n, size)]


def test_padding_repeats_the_last_row_and_refuses_to_shrink():
    tree = dict(a=np.array([[1.0, 2.0], [3.0, 4.0]]))
    np.testing.assert_array_equal(pad_to(tree, 4)["a"], [[1, 2], [3, 4], [3, 4], [3, 4]])
    padded, n = pad_batch(tree, 3)
    assert n == 2 and padded["a"].shape == (3, 2)
    with pytest.raises(ValueError, match="larger than the chunk size"):
        pad_to(tree, 1)
    m = jaxfdi.Metrics(**{f.name: np.arange(4) for f in dataclasses.fields(jaxfdi.Metrics)})
    assert take_rows(m, [3, 1]).detected.tolist() == [3, 1]
