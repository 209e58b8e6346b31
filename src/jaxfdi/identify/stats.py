"""What a fit's data say about its parameters: the training/validation split over recordings,
and the Gauss-Newton uncertainty and identifiability of a least-squares fit.

At a least-squares minimum with residuals ``r (n,)`` and their Jacobian ``J (n, P)`` in the
physical parameters, the Gauss-Newton matrix ``J^T J`` is the curvature of ``|r|^2 / 2`` and
``sigma^2 (J^T J)^-1`` with ``sigma^2 = |r|^2 / (n - P - nuisance)`` the parameters' covariance
(noise independent of the regressors). Its near-null directions are the parameter
combinations the data do not fix: they are computed on the columns scaled by each parameter's
size (a relative change for a positive parameter), so that a condition number compares
parameters of different units.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import jax
import numpy as np

from jaxfdi._validation import check_range
from jaxfdi.data.recording import Recording

RCOND = 1e-6  # singular values of the scaled Jacobian below this times the largest: not identifiable
TERM = 0.05  # a combination names the parameters whose weight is at least this times the largest


@dataclasses.dataclass(frozen=True)
class Uncertainty:
    """Gauss-Newton uncertainty and identifiability of ``P`` fitted parameters.

    Attributes:
      names: (P,) parameter names (``tau1``, ``K1``, ``masses2``, ...).
      value: (P,) the estimates, in physical units.
      std_error: (P,) standard errors ``sigma sqrt(diag((J^T J)^+))``, physical units; inf for
        a parameter that takes part in a near-null direction.
      sigma: the residuals' standard deviation (their unit), dof-corrected.
      condition: condition number of the column-scaled ``J^T J`` (inf when singular).
      singular: (P,) singular values of the column-scaled Jacobian, largest first.
      null_directions: the combinations the data do not fix, one string each: weights of the
        scaled parameters (relative changes), e.g. ``"0.71 tau1 - 0.71 K1"``.
      unidentifiable: names of the parameters taking part in them.
    """

    names: tuple
    value: np.ndarray
    std_error: np.ndarray
    sigma: float
    condition: float
    singular: np.ndarray
    null_directions: tuple
    unidentifiable: tuple

    def as_dict(self) -> dict:
        """JSON-ready: per parameter its value and standard error, and the identifiability."""
        return dict(
            parameters={n: dict(value=float(v), std_error=float(s)) for n, v, s in zip(self.names, self.value, self.std_error)},
            sigma=self.sigma,
            condition=self.condition,
            null_directions=list(self.null_directions),
            unidentifiable=list(self.unidentifiable),
        )


def combination(weights: np.ndarray, names: Sequence[str]) -> str:
    """``weights (P,)`` of ``names`` as ``"0.71 tau1 - 0.71 K1"``: the terms of at least
    ``TERM`` of the largest weight, largest first, the sign of the largest made positive."""
    w = np.asarray(weights, np.float64)
    big = np.abs(w).max()
    w = w * np.sign(w[np.argmax(np.abs(w))])
    order = [i for i in np.argsort(-np.abs(w)) if abs(w[i]) >= TERM * big]
    text = ""
    for k, i in enumerate(order):
        sign = "-" if w[i] < 0 else ("+" if k else "")
        text += f"{' ' if k else ''}{sign}{' ' if k else ''}{abs(w[i]):.2g} {names[i]}"
    return text


def gauss_newton(jac, residual, names: Sequence[str], value, scale, nuisance: int = 0, rcond: float = RCOND) -> Uncertainty:
    """``Uncertainty`` from the Jacobian ``jac (n, P)`` of the residuals ``residual (n,)`` in the
    physical parameters ``value (P,)`` at the fit.

    Args:
      scale: (P,) > 0, each parameter's size (its value for a positive parameter, 1 in its
        unit for an offset): the columns are scaled by it before the condition number and the
        null directions are computed.
      nuisance: parameters eliminated inside the fit (initial states), counted in the dof.
      rcond: scaled singular values below ``rcond`` times the largest are null directions.
    """
    jac, residual = np.asarray(jac, np.float64), np.asarray(residual, np.float64)
    value, scale = np.asarray(value, np.float64), np.asarray(scale, np.float64)
    n, p = jac.shape
    dof = max(n - p - nuisance, 1)
    sigma = float(np.sqrt(residual @ residual / dof))
    scaled = jac * scale
    _, s, vt = np.linalg.svd(scaled, full_matrices=False)
    keep = s > rcond * s[0] if s[0] > 0 else np.zeros_like(s, bool)
    null = vt[~keep]
    # the pseudo-inverse on the directions the data fix, back in physical units
    cov = (vt[keep].T / s[keep] ** 2) @ vt[keep] * np.outer(scale, scale) * sigma**2
    std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    involved = (null**2).sum(axis=0) > TERM**2 if null.size else np.zeros(p, bool)
    std = np.where(involved, np.inf, std)
    condition = float((s[0] / s[-1]) ** 2) if s[-1] > 0 else float("inf")
    names = tuple(names)
    return Uncertainty(
        names=names,
        value=value,
        std_error=std,
        sigma=sigma,
        condition=condition,
        singular=s,
        null_directions=tuple(combination(v, names) for v in null),
        unidentifiable=tuple(nm for nm, bad in zip(names, involved) if bad),
    )


def split_recordings(n: int, validation) -> tuple[np.ndarray, np.ndarray]:
    """``(training, validation)`` indices of ``n`` recordings. ``validation``: a fraction in
    [0, 1) (the last ``round(fraction n)`` recordings, at least one when the fraction is > 0
    and ``n >= 2``), or the indices of the validation recordings. At least one recording
    trains."""
    if isinstance(validation, (float, np.floating)) and not isinstance(validation, bool):
        check_range("validation (fraction of the recordings)", validation, 0.0, 1.0, hi_open=True)
        count = min(max(int(round(validation * n)), int(validation > 0 and n >= 2)), n - 1)
        val = np.arange(n - count, n)
    else:
        val = np.unique(np.asarray(validation, np.int64).reshape(-1)) if np.size(validation) else np.zeros(0, np.int64)
        if val.size and (val.min() < 0 or val.max() >= n):
            raise ValueError(f"validation indices must lie in [0, {n - 1}] (the {n} recordings), got {np.asarray(validation).tolist()}")
    train = np.setdiff1d(np.arange(n), val)
    if train.size == 0:
        raise ValueError(f"validation takes all {n} recordings; at least one must remain for the fit")
    return train, val


def take(rec: Recording, index) -> Recording:
    """The recordings ``index`` of a padded batch ``rec`` (arrays (B, N, ...)), as a batch."""
    index = np.asarray(index, np.int64)
    arrays = jax.tree_util.tree_map(lambda x: np.asarray(x)[index], rec)
    return dataclasses.replace(arrays, source=tuple(rec.source[i] for i in index))
