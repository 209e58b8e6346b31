"""``jaxfdi.identify.optimize.minimize``: L-BFGS, Adam and Levenberg-Marquardt reach the known
minimum of test functions, the model evaluations are counted as documented, the budget holds and
progress is reported."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxfdi.identify.optimize import GRADIENT_EVALS, minimize


def rosenbrock(x, data):
    return jnp.sum(data["a"] * (x[1:] - x[:-1] ** 2) ** 2 + (1 - x[:-1]) ** 2)


def linear_residuals(x, data):
    return data["m"] @ x - data["b"]


def quadratic(x, data):
    r = linear_residuals(x, data)
    return r @ r


def rosenbrock_residuals(x, data):
    return jnp.concatenate([jnp.sqrt(data["a"]) * (x[1:] - x[:-1] ** 2), 1 - x[:-1]])


def test_lbfgs_finds_the_minimum_of_the_rosenbrock_function_and_counts_evaluations():
    calls = []
    best = minimize(rosenbrock, jnp.zeros(4), dict(a=jnp.asarray(100.0)), max_evals=2000, tol=1e-14, progress=lambda *a: calls.append(a))
    np.testing.assert_allclose(best.x, np.ones(4), atol=1e-5)
    assert best.converged and best.loss < 1e-10 and best.evals % GRADIENT_EVALS == 0
    assert len(calls) == best.iterations and calls[-1][1] == 2000 and calls[-1][0] == best.evals
    assert np.all(np.diff(best.history) <= 0) and best.history[0] == pytest.approx(3.0)  # f(0) = 3 (4 dims)


def test_a_least_squares_problem_converges_to_the_normal_equations_solution():
    rng = np.random.default_rng(0)
    m, b = rng.normal(size=(30, 5)), rng.normal(size=30)
    ref = np.linalg.lstsq(m, b, rcond=None)[0]
    d = dict(m=jnp.asarray(m), b=jnp.asarray(b))
    for method, kwargs in (("lbfgs", {}), ("adam", dict(learning_rate=0.05, max_evals=20_000)), ("levenberg_marquardt", {})):
        best = minimize(quadratic, jnp.zeros(5), d, method=method, residuals=linear_residuals, tol=1e-13, **kwargs)
        np.testing.assert_allclose(best.x, ref, atol=1e-4 if method == "adam" else 1e-7)
        if method == "levenberg_marquardt":  # exact Gauss-Newton model: the first steps nearly solve it
            assert best.iterations <= 4


def test_levenberg_marquardt_solves_the_rosenbrock_function_and_counts_a_jacobian_as_p_plus_one():
    calls = []
    d = dict(a=jnp.asarray(100.0))
    best = minimize(
        rosenbrock,
        jnp.zeros(4),
        d,
        method="levenberg_marquardt",
        residuals=rosenbrock_residuals,
        max_evals=2000,
        tol=1e-14,
        progress=lambda *a: calls.append(a),
    )
    np.testing.assert_allclose(best.x, np.ones(4), atol=1e-6)
    assert best.converged and best.loss < 1e-12 and np.all(np.diff(best.history) < 0)
    assert len(calls) == best.iterations and calls[-1][0] == best.evals
    # one Jacobian (4 + 1) per accepted point after the first, plus at least one trial each
    assert best.evals >= 5 * best.iterations + best.iterations
    lbfgs = minimize(rosenbrock, jnp.zeros(4), d, max_evals=2000, tol=1e-14)
    # the Gauss-Newton model of a sum of squares: fewer steps, though a Jacobian of four
    # parameters costs more passes than a gradient (143 against L-BFGS's 100 here)
    assert best.iterations < lbfgs.iterations
    # the budget holds, also when it ends inside the trial steps
    for budget in (5, 7, 23):
        assert minimize(rosenbrock, jnp.zeros(4), d, method="levenberg_marquardt", residuals=rosenbrock_residuals, max_evals=budget).evals <= budget


def test_the_budget_is_kept_and_bad_settings_are_refused():
    best = minimize(rosenbrock, jnp.zeros(4), dict(a=jnp.asarray(100.0)), max_evals=40)
    assert best.evals <= 40 and not best.converged and best.loss < 3.0
    for kwargs, msg in (
        (dict(method="bfgs"), "method must be one of"),
        (dict(max_evals=0), "max_evals"),
        (dict(tol=-1.0), "tol"),
        (dict(method="levenberg_marquardt"), "needs the residuals"),
    ):
        with pytest.raises(ValueError, match=msg):
            minimize(rosenbrock, jnp.zeros(4), dict(a=jnp.asarray(1.0)), **kwargs)
