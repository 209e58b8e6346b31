"""``jaxfdi.identify.stats``: Gauss-Newton standard errors equal the textbook ones of linear
least squares, collinear parameters are named unidentifiable, the split over recordings and the
sub-batch are right."""

import numpy as np
import pytest

from jaxfdi import data
from jaxfdi.identify.stats import combination, gauss_newton, split_recordings, take


def test_standard_errors_of_a_linear_fit_are_the_textbook_ones():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(200, 3)) * [1.0, 10.0, 0.1]
    beta = np.array([2.0, -0.5, 30.0])
    y = x @ beta + rng.normal(size=200) * 0.3
    fit = np.linalg.lstsq(x, y, rcond=None)[0]
    resid = y - x @ fit
    sigma2 = resid @ resid / (200 - 3)
    ref = np.sqrt(np.diag(np.linalg.inv(x.T @ x)) * sigma2)
    # the residuals r = x beta - y have the Jacobian x
    out = gauss_newton(x, -resid, ["a", "b", "c"], fit, np.abs(fit))
    np.testing.assert_allclose(out.std_error, ref, rtol=1e-10)
    assert out.sigma == pytest.approx(np.sqrt(sigma2)) and out.unidentifiable == () and np.isfinite(out.condition)
    scaled = x * np.abs(fit)
    assert out.condition == pytest.approx(np.linalg.cond(scaled.T @ scaled), rel=1e-8)
    # nuisance parameters take degrees of freedom
    assert gauss_newton(x, -resid, "abc", fit, np.abs(fit), nuisance=7).sigma == pytest.approx(np.sqrt(resid @ resid / 190))


def test_collinear_parameters_are_named_and_get_no_finite_error():
    rng = np.random.default_rng(4)
    x = rng.normal(size=(100, 2))
    jac = np.column_stack([x[:, 0], x[:, 1], 2.0 * x[:, 1]])  # c acts only as b + 2 c
    out = gauss_newton(jac, rng.normal(size=100), ["a", "b", "c"], [1.0, 1.0, 1.0], [1.0, 1.0, 1.0])
    assert out.unidentifiable == ("b", "c") and len(out.null_directions) == 1 and out.condition > 1e20
    assert out.null_directions[0] == "0.89 b - 0.45 c"  # b + 2c unchanged along (2, -1) / sqrt(5)
    assert np.isfinite(out.std_error[0]) and np.all(np.isinf(out.std_error[1:]))
    assert combination(np.array([0.001, -0.6, 0.8]), ["x", "y", "z"]) == "0.8 z - 0.6 y"
    assert set(out.as_dict()["parameters"]) == {"a", "b", "c"}


def test_split_over_recordings():
    assert [a.tolist() for a in split_recordings(8, 0.25)] == [[0, 1, 2, 3, 4, 5], [6, 7]]
    assert [a.tolist() for a in split_recordings(2, 0.1)] == [[0], [1]]  # at least one held out
    assert [a.tolist() for a in split_recordings(1, 0.25)] == [[0], []]  # but one must train
    assert [a.tolist() for a in split_recordings(5, [3, 1])] == [[0, 2, 4], [1, 3]]
    assert [a.tolist() for a in split_recordings(3, 0.0)] == [[0, 1, 2], []]
    for bad, msg in ((1.0, "validation"), ([5], r"\[0, 4\]"), ([0, 1, 2, 3, 4], "at least one")):
        with pytest.raises(ValueError, match=msg):
            split_recordings(5, bad)


def test_take_picks_recordings_of_a_padded_batch():
    recs = [
        data.Recording(
            t=np.arange(n) * 0.1,
            y=np.full((n, 2), n),
            u=None,
            tau=np.zeros((n, 2)),
            x_g=None,
            fault=None,
            mask=np.ones(n, bool),
            start=np.asarray(0.0),
            source=f"r{n}",
        )
        for n in (3, 5, 4)
    ]
    sub = take(data.pad_recordings(recs), [2, 0])
    assert sub.source == ("r4", "r3") and sub.y.shape == (2, 5, 2) and sub.u is None
    np.testing.assert_array_equal(sub.mask.sum(axis=1), [4, 3])
    np.testing.assert_array_equal(sub.y[:, 0, 0], [4, 3])
