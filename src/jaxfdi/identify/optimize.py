"""The gradient fit of ``jaxfdi.identify``: a smooth loss of unconstrained parameters minimised by
optax's L-BFGS (``optax.scale_by_lbfgs``: the inverse-Hessian estimate from the last steps'
gradients) with a backtracking (Armijo) line search, or by Adam, one iteration at a time so the
caller sees progress and the count of model evaluations.

The line search runs on the host around one compiled value-and-gradient of the loss: optax's
own line searches put the loss inside a compiled ``while_loop`` (one copy for the trial points,
one for the gradient), which compiled six to ten times longer than the loss itself on the
fits here, for the same iterations.

A *model evaluation* is one pass through the model: a value is one, a value with its gradient
two (reverse mode: the forward pass and the adjoint pass, which costs about as much; measured
on the servo fit). ``Minimum.evals`` counts them, so that a derivative-free method can be given
the same budget.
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

METHODS = ("lbfgs", "adam")
GRADIENT_EVALS = 2  # model evaluations of a value with its gradient (module docstring)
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


def minimize(
    loss: Callable[[jax.Array, object], jax.Array],
    x0,
    data=None,
    *,
    method: str = "lbfgs",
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
    """
    max_evals = check_positive_int("max_evals (model evaluations)", max_evals)
    tol = check_positive("tol (relative decrease)", tol)
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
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
