"""Inverse sensitivity: least-squares estimates of the fault parameters from residual
deviations over a window, to report beside the threshold logic; and ``with_faults``, a
scenario with given fault parameters added (to simulate the faulty run)."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
from numpy.typing import ArrayLike

from jaxfdi._validation import as_float_array, check_range, numeric_array
from jaxfdi.core.diagnosis import GRIPPER, output_names
from jaxfdi.sensitivity.names import Window, fault_names, window_mask
from jaxfdi.sensitivity.runs import Sensitivity, perturbed
from jaxfdi.sensitivity.signature import stacked
from jaxfdi.sim.records import Scenario, Trajectory


@dataclasses.dataclass(frozen=True)
class InverseEstimate:
    """Least-squares fault parameters from residual deviations (``inverse_sensitivity``).

    estimate: (B, n_faults) or (n_faults,) the parameters (k, rad, m as ``fault_unit``).
    fault_names: the columns.
    residual_rms: (B,) or () RMS of what the fit leaves, in thresholds.
    deviation_rms: (B,) or () RMS of the deviations themselves, in thresholds.
    condition: condition number of the stacked sensitivity block (threshold-scaled).
    rank: its numerical rank (below ``n_faults``: some faults cannot be separated).
    """

    estimate: np.ndarray
    fault_names: tuple
    residual_rms: np.ndarray
    deviation_rms: np.ndarray
    condition: float
    rank: int


def residuals_of(sens: Sensitivity, trajectory: Trajectory) -> np.ndarray:
    """The residuals of ``sens``'s output set from a recorded ``Trajectory`` ((B,) N, n_res):
    ``x_c1`` (V) on the chosen encoders, ``r_g`` (m) with the gripper. Simulate it with the same outputs."""
    names = output_names(sens.n_joints)
    enc = [i for i, n in enumerate(names[:-1]) if n in sens.output_set]
    parts = [np.asarray(trajectory.x_c1, np.float64)[..., enc]]
    if GRIPPER in sens.output_set:
        parts.append(np.asarray(trajectory.gripper_residual, np.float64))
    return np.concatenate(parts, axis=-1)


def checked_observed(sens: Sensitivity, observed: ArrayLike | Trajectory) -> np.ndarray:
    """``observed`` ((B,) N, n_res) as float64, from a ``Trajectory`` if given one (``ValueError``
    for a shape other than ``sens.nominal_residuals``' or a NaN/inf)."""
    if isinstance(observed, Trajectory):
        observed = residuals_of(sens, observed)
    obs = numeric_array("observed", observed).astype(np.float64)
    nominal = np.asarray(sens.nominal_residuals)
    if obs.shape != nominal.shape:
        raise ValueError(
            f"observed must have shape {nominal.shape} (the residuals {', '.join(sens.residual_names)} over {len(sens.t)} samples), got {obs.shape}"
        )
    if not np.all(np.isfinite(obs)):
        raise ValueError("observed must be finite (no NaN or inf)")
    return obs


def inverse_sensitivity(sens: Sensitivity, observed: ArrayLike | Trajectory, *, window: Window = None, rcond: float = 1e-10) -> InverseEstimate:
    """Fault parameters that best explain observed residuals, by least squares on the
    sensitivity matrix: ``min_p sum_{n in window} |W (r_n - r_nominal,n - S_n p)|^2`` with ``W``
    the inverse alarm thresholds (linear in ``p``: valid for small faults).

    Args:
      sens: the ``Sensitivity`` of the output set that computed the residuals.
      observed: the residuals ((B,) N, n_res) of ``sens.residual_names`` (V, m), or a recorded
        ``Trajectory`` (``jaxfdi.simulate(..., record=True)`` with the same outputs and horizon).
      window: (t0, t1) s, the samples used (default all).
      rcond: the cut-off of ``numpy.linalg.lstsq`` for small singular values.
    Returns:
      an ``InverseEstimate``.
    """
    obs = checked_observed(sens, observed)
    nominal = np.asarray(sens.nominal_residuals)
    mask = window_mask(sens.t, window)
    scale = np.asarray(sens.residual_scale)
    dev = (obs - nominal).reshape((-1,) + nominal.shape[-2:])[:, mask] / scale[None, None, :]
    s = stacked(sens, window)  # (B, n, n_res, n_faults)
    b = dev.shape[0]
    est, left, cond, rank = [], [], [], []
    for k in range(b):
        a = s[k].reshape(-1, s.shape[-1])
        y = dev[k].reshape(-1)
        p, _, r, sv = np.linalg.lstsq(a, y, rcond=rcond)
        est.append(p)
        left.append(np.sqrt(np.mean((y - a @ p) ** 2)))
        rank.append(int(r))
        cond.append(float(sv[0] / sv[-1]) if sv.size and sv[-1] > 0 else float("inf"))
    dev_rms = np.sqrt(np.mean(dev.reshape(b, -1) ** 2, axis=1))
    first = (lambda x: np.asarray(x)) if sens.batched else (lambda x: np.asarray(x)[0])
    return InverseEstimate(
        estimate=first(est), fault_names=sens.fault_names, residual_rms=first(left), deviation_rms=first(dev_rms), condition=max(cond), rank=min(rank)
    )


def with_faults(scenario: Scenario, values: dict[str, float]) -> Scenario:
    """``scenario`` (concrete, any batch shape) with fault parameters added: ``{name: value}`` of
    ``fault_names`` (k for ``A``, rad for ``E``, m for ``G``), acting from the scenario's onsets;
    checked like ``make_scenarios`` (an actuator level must stay in [0, 1])."""
    n_joints = np.shape(scenario.theta_start)[-1]
    names = fault_names(n_joints)
    p = np.zeros(len(names))
    for name, value in values.items():
        if name not in names:
            raise ValueError(f"faults: unknown fault {name!r}; known: {', '.join(names)}")
        p[names.index(name)] = float(as_float_array(f"fault {name}", value, ()))
    batch = np.shape(scenario.theta_start)[:-1]
    out = perturbed(
        jax.tree_util.tree_map(lambda x: np.asarray(x).reshape((-1,) + np.shape(x)[len(batch) :]), scenario),
        np.broadcast_to(p, (max(1, int(np.prod(batch, dtype=int))), p.size)),
        n_joints,
    )
    out = jax.tree_util.tree_map(lambda x: np.asarray(x).reshape(batch + np.shape(x)[1:]), out)
    check_range("fault (actuator level k)", np.asarray(out.fault), 0.0, 1.0)
    return out
