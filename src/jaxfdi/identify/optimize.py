"""The gradient fit of ``jaxfdi.identify``: a smooth loss of unconstrained parameters minimised by
optax's L-BFGS (``optax.scale_by_lbfgs``: the inverse-Hessian estimate from the last steps'
gradients) with a backtracking (Armijo) line search, by Adam, or, where the loss is a sum of
squared residuals, by Levenberg-Marquardt (the residuals' Jacobian by forward mode, the damped
Gauss-Newton step solved on the host in float64), one iteration at a time so the caller sees
progress and the count of model evaluations.

The line search runs on the host around one compiled value-and-gradient of the loss: optax's
own line searches put the loss inside a compiled ``while_loop`` (one copy for the trial points,
one for the gradient), which compiled six to ten times longer than the loss itself on the
fits here, for the same iterations.

A *model evaluation* is one pass through the model: a value is one, a value with its gradient
two (reverse mode: the forward pass and the adjoint pass, which costs about as much; measured
on the servo fit), a Jacobian of ``P`` parameters ``P + 1`` (forward mode: the pass and one
tangent per parameter). ``Minimum.evals`` counts them, so that a derivative-free method can be
given the same budget.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxfdi._validation import check_positive, check_positive_int
from jaxfdi.batching import Progress

METHODS = ("lbfgs", "adam", "levenberg_marquardt")
GRADIENT_EVALS = 2  # model evaluations of a value with its gradient (module docstring)
DAMPING = 1e-3  # Levenberg-Marquardt's first damping, relative to the diagonal of J^T J
ARMIJO = 1e-4  # sufficient decrease of the line search, relative to the slope
MAX_TRIALS = 30  # trial points of one line search (step halved each time)
PATIENCE = 20  # Adam iterations without a new lowest loss (by tol) that end the fit


@dataclasses.dataclass(frozen=True)
class Minimum:
    """What ``minimize`` found.

    Attributes:
      x: (P,) float64, the parameters at the lowest loss seen.
      loss: the loss there.
      evals: model evaluations spent (a value with its gradient counts ``GRADIENT_EVALS``).
      iterations: optimiser iterations.
      history: (iterations + 1,) the loss at the start and after each iteration.
      converged: True when the loss stopped decreasing by ``tol`` relative (``minimize``;
        else the budget ran out, or the line search found no lower point).
    """

    x: np.ndarray
    loss: float
    evals: int
    iterations: int
    history: np.ndarray
    converged: bool


@functools.lru_cache(maxsize=32)
def compiled(loss):
    """``(value_and_grad, value)`` of ``loss(x, data)``, jitted once per (module-level) loss, so
    a second fit of the same shapes compiles nothing."""
    return jax.jit(jax.value_and_grad(loss)), jax.jit(loss)


@functools.lru_cache(maxsize=8)
def lbfgs_direction(memory: int):
    """The jitted L-BFGS direction ``(grad, state, x) -> (-H grad, state)`` (``optax.scale_by_lbfgs``)."""
    transform = optax.scale_by_lbfgs(memory_size=memory)

    @jax.jit
    def direction(grad, state, x):
        update, state = transform.update(grad, state, x)
        return -update, state

    return transform.init, direction


@functools.lru_cache(maxsize=32)
def compiled_normal(residuals):
    """The jitted ``(x, data) -> (r . r, J^T J (P, P), J^T r (P,))`` of ``residuals(x, data) ->
    (R,)``, the Jacobian ``J (R, P)`` by forward mode, once per (module-level) function."""

    @jax.jit
    def normal(x, data):
        jac, r = jax.jacfwd(lambda x: (residuals(x, data),) * 2, has_aux=True)(x)
        return jnp.vdot(r, r), jac.T @ jac, jac.T @ r

    return normal


def minimize(
    loss: Callable[[jax.Array, object], jax.Array],
    x0,
    data=None,
    *,
    method: str = "lbfgs",
    residuals: Callable[[jax.Array, object], jax.Array] | None = None,
    max_evals: int = 400,
    tol: float = 1e-10,
    learning_rate: float = 0.01,
    memory: int = 20,
    progress: Progress | None = None,
) -> Minimum:
    """Minimises ``loss(x (P,), data) -> ()`` over ``x`` from ``x0 (P,)``; ``data`` (a pytree of
    arrays, the recordings) is an argument of the compiled loss, not a constant in it.

    Stops when an iteration lowers the loss by less than ``tol`` relative (for Adam, whose
    steps need not descend: ``PATIENCE`` iterations without a new lowest loss by ``tol``), when ``max_evals`` model evaluations are spent, or when
    the line search finds no lower point. ``progress(evals, max_evals, {"loss": ...})`` after
    each iteration. ``learning_rate`` is Adam's step, ``memory`` the L-BFGS history length.
    ``"levenberg_marquardt"`` needs ``residuals(x, data) -> (R,)`` with ``loss == sum of their
    squares``.
    """
    max_evals = check_positive_int("max_evals (model evaluations)", max_evals)
    tol = check_positive("tol (relative decrease)", tol)
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    if method == "levenberg_marquardt":
        if residuals is None:
            raise ValueError("method 'levenberg_marquardt' needs the residuals whose sum of squares is the loss")
        return levenberg_marquardt(loss, residuals, data, jnp.asarray(x0), dict(tol=tol, max_evals=max_evals), progress)
    value_and_grad, _ = compiled(loss)
    x = jnp.asarray(x0)
    value, grad = value_and_grad(x, data)
    run = lbfgs_iterations if method == "lbfgs" else adam_iterations
    settings = dict(tol=tol, max_evals=max_evals, learning_rate=check_positive("learning_rate", learning_rate), memory=check_positive_int("memory", memory))
    return run(loss, data, x, float(value), grad, settings, progress)


def lbfgs_iterations(loss, data, x, value: float, grad, settings: dict, progress) -> Minimum:
    """The L-BFGS loop of ``minimize`` from ``x`` (its ``value`` and ``grad`` known)."""
    value_and_grad, _ = compiled(loss)
    init, direction = lbfgs_direction(settings["memory"])
    state = init(x)
    history, evals, converged = [value], GRADIENT_EVALS, False
    while evals < settings["max_evals"] and np.isfinite(value):
        d, state = direction(grad, state, x)
        slope = float(jnp.vdot(d, grad))
        if not slope < 0:  # not a descent direction (a poor curvature estimate): the gradient's
            d, slope, state = -grad, -float(jnp.vdot(grad, grad)), init(x)
        step, accepted = 1.0, None
        for _ in range(MAX_TRIALS):
            if evals >= settings["max_evals"]:
                break
            trial = x + step * d
            v, g = value_and_grad(trial, data)
            evals += GRADIENT_EVALS
            if np.isfinite(float(v)) and float(v) <= value + ARMIJO * step * slope:
                accepted = (trial, float(v), g)
                break
            step *= 0.5
        if accepted is None:
            break
        decrease = (value - accepted[1]) / max(abs(accepted[1]), 1e-300)
        x, value, grad = accepted
        history.append(value)
        if progress is not None:
            progress(min(evals, settings["max_evals"]), settings["max_evals"], {"loss": f"{value:.4g}"})
        if decrease < settings["tol"]:
            converged = True
            break
    return Minimum(np.asarray(x, np.float64), value, evals, len(history) - 1, np.asarray(history), converged)


def adam_iterations(loss, data, x, value: float, grad, settings: dict, progress) -> Minimum:
    """The Adam loop of ``minimize`` (the lowest point seen is kept)."""
    value_and_grad, _ = compiled(loss)
    opt = optax.adam(settings["learning_rate"])
    update = jax.jit(opt.update)
    state = opt.init(x)
    best_x, best = np.asarray(x, np.float64), value
    history, evals, flat, converged = [value], GRADIENT_EVALS, 0, False
    while evals < settings["max_evals"]:
        updates, state = update(grad, state, x)
        x = optax.apply_updates(x, updates)
        v, grad = value_and_grad(x, data)
        evals += GRADIENT_EVALS
        v = float(v)
        if not np.isfinite(v):
            break
        history.append(v)
        decrease = (best - v) / max(abs(v), 1e-300)
        if v < best:
            best, best_x = v, np.asarray(x, np.float64)
        flat = flat + 1 if decrease < settings["tol"] else 0
        if progress is not None:
            progress(min(evals, settings["max_evals"]), settings["max_evals"], {"loss": f"{v:.4g}"})
        if flat >= PATIENCE:
            converged = True
            break
    return Minimum(best_x, best, evals, len(history) - 1, np.asarray(history), converged)


def levenberg_marquardt(loss, residuals, data, x, settings: dict, progress) -> Minimum:
    """The Levenberg-Marquardt loop of ``minimize``: the step ``(A + lambda diag A) d = -g`` of
    the Gauss-Newton model (``A = J^T J``, ``g = J^T r``; the diagonal floored so a direction the
    data do not see stays damped), accepted where the loss falls; ``lambda`` follows the ratio of
    the actual to the predicted decrease (Nielsen's rule), doubling its growth at each refusal."""
    normal, (_, value_of) = compiled_normal(residuals), compiled(loss)
    n = int(np.size(x))
    value, a, g = (np.asarray(v, np.float64) for v in normal(x, data))
    value, evals, history, converged = float(value), n + 1, [float(value)], False
    lam, grow = DAMPING, 2.0
    while evals < settings["max_evals"] and np.isfinite(value):
        if not np.any(g):  # a stationary point of the Gauss-Newton model: no step can descend
            converged = True
            break
        diag = np.maximum(np.diag(a), 1e-12 * max(float(np.max(np.diag(a))), 1e-300))
        accepted = None
        while evals < settings["max_evals"] and lam < 1e16:
            step = np.linalg.solve(a + lam * np.diag(diag), -g)
            trial = x + jnp.asarray(step, x.dtype)
            v = float(value_of(trial, data))
            evals += 1
            predicted = -(2.0 * g @ step + step @ a @ step)
            if np.isfinite(v) and v < value and predicted > 0:
                rho = (value - v) / predicted
                lam, grow = lam * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), 2.0
                accepted = (trial, v)
                break
            lam, grow = lam * grow, grow * 2.0
        if accepted is None:
            break
        decrease = (value - accepted[1]) / max(abs(accepted[1]), 1e-300)
        x, value = accepted
        history.append(value)
        if progress is not None:
            progress(min(evals, settings["max_evals"]), settings["max_evals"], {"loss": f"{value:.4g}"})
        if value == 0.0 or decrease < settings["tol"] or evals + n + 1 > settings["max_evals"]:
            converged = value == 0.0 or decrease < settings["tol"]  # 0: an exact fit
            break
        _, a, g = (np.asarray(v, np.float64) for v in normal(x, data))
        evals += n + 1
    return Minimum(np.asarray(x, np.float64), value, evals, len(history) - 1, np.asarray(history), converged)
