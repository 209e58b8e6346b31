"""Fault signatures and isolability from a ``Sensitivity``.

* ``signature_matrix``: residual rows by fault columns, the RMS of each sensitivity over a
  window, each residual in units of its alarm threshold, each fault column divided by its
  largest entry, thresholded (``tol``);
* ``isolability`` / ``ambiguous_pairs`` / ``undetectable`` / ``isolable_faults``: the structural
  result, a pair of faults is distinguishable when both are detectable and their columns differ;
* ``isolability_index``: the smallest angle between two fault directions and the condition
  number of the stacked block, a quantitative margin beside the structural yes/no.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from jaxfdi.sensitivity.names import DEFAULT_TOL, Names, Window, check_faults_names, check_tol, window_mask
from jaxfdi.sensitivity.runs import Sensitivity


def stacked(sens: Sensitivity, window: Window = None) -> np.ndarray:
    """(B, n, n_res, n_faults): the threshold-scaled residual sensitivities inside the window
    (``n`` samples; B = 1 for an unbatched ``sens``), in thresholds per unit of each fault."""
    res = np.asarray(sens.residuals).reshape((-1,) + np.shape(sens.residuals)[-3:])
    return res[:, window_mask(sens.t, window)] / np.asarray(sens.residual_scale)[None, None, :, None]


def rms_matrix(sens: Sensitivity, window: Window = None) -> np.ndarray:
    """(n_res, n_faults): the RMS over the window (and the scenarios) of each residual's
    sensitivity to each fault, in thresholds per unit of the fault parameter."""
    s = stacked(sens, window)
    return np.sqrt(np.mean(s * s, axis=(0, 1)))


def output_rms(sens: Sensitivity, window: Window = None) -> np.ndarray:
    """(n_out, n_faults): the RMS over the window (and the scenarios) of each measured output's
    sensitivity to each fault (rad or m per unit of the fault parameter)."""
    out = np.asarray(sens.outputs).reshape((-1,) + np.shape(sens.outputs)[-3:])[:, window_mask(sens.t, window)]
    return np.sqrt(np.mean(out * out, axis=(0, 1)))


def normalised_signature(sens: Sensitivity, window: Window = None) -> np.ndarray:
    """(n_res, n_faults): ``rms_matrix`` with each fault column divided by its largest entry
    (0 for a fault no residual sees); dimensionless, independent of the fault parameters' units."""
    rms = rms_matrix(sens, window)
    top = rms.max(axis=0, keepdims=True)
    return np.where(top > 0, rms / np.where(top > 0, top, 1.0), 0.0)


def signature_matrix(sens: Sensitivity, *, tol: float = DEFAULT_TOL, window: Window = None) -> np.ndarray:
    """The fault signature matrix, (n_res, n_faults) bool: residual ``r`` responds to fault
    ``f`` when its RMS sensitivity over the window, in units of its alarm threshold, is above
    ``tol`` times the largest of fault ``f``'s column. A column of zeros: an undetectable fault."""
    tol = check_tol(tol)
    return normalised_signature(sens, window) > tol


def detectable(signature: ArrayLike) -> np.ndarray:
    """(n_faults,) bool: the faults some residual of ``signature (n_res, n_faults)`` responds to."""
    return np.asarray(signature, bool).any(axis=0)


def isolability(signature: ArrayLike) -> np.ndarray:
    """(n_faults, n_faults) bool from ``signature (n_res, n_faults)``: faults ``i`` and ``j`` are
    distinguishable (both detectable, different signature columns); the diagonal says whether
    each fault is detectable."""
    sig = np.asarray(signature, bool)
    det = detectable(sig)
    differ = np.any(sig[:, :, None] != sig[:, None, :], axis=0)
    out = det[:, None] & det[None, :] & differ
    np.fill_diagonal(out, det)
    return out


def ambiguous_pairs(signature: ArrayLike, fault_names: Sequence[str]) -> list[tuple[str, str]]:
    """Pairs ``(f, g)`` of detectable faults with the same column of ``signature (n_res,
    n_faults)``: the residuals cannot tell them apart (reported ambiguous, not mis-isolated)."""
    sig = np.asarray(signature, bool)
    det = detectable(sig)
    n = sig.shape[1]
    return [(fault_names[i], fault_names[j]) for i in range(n) for j in range(i + 1, n) if det[i] and det[j] and np.array_equal(sig[:, i], sig[:, j])]


def undetectable(signature: ArrayLike, fault_names: Sequence[str]) -> list[str]:
    """The faults (columns of ``signature (n_res, n_faults)``) no residual responds to."""
    return [f for f, d in zip(fault_names, detectable(signature)) if not d]


def isolable_faults(signature: ArrayLike, fault_names: Sequence[str]) -> list[str]:
    """The faults (columns of ``signature (n_res, n_faults)``) that are detectable and
    distinguishable from every other fault of the columns."""
    iso = isolability(signature)
    n = iso.shape[0]
    return [fault_names[i] for i in range(n) if all(iso[i, j] for j in range(n))]


@dataclasses.dataclass(frozen=True)
class IsolabilityIndex:
    """The quantitative isolability of a set of faults.

    angle: smallest angle in degrees (0 to 90) between two fault directions (the residual
      sensitivities stacked over the window and the scenarios, threshold-scaled); 90 for a
      single fault, 0 when one is undetectable.
    pair: the two faults at that angle (``None`` for a single fault).
    angles: (n_faults, n_faults) every pairwise angle in degrees.
    condition: condition number of the stacked block with unit columns (1: orthogonal fault
      directions; inf: some fault or combination leaves no trace).
    """

    angle: float
    pair: tuple | None
    angles: np.ndarray
    condition: float


def pairwise_angles(unit: np.ndarray, dead: np.ndarray) -> np.ndarray:
    """(n_faults, n_faults) degrees between the unit columns of ``unit (m, n_faults)``; 0 on the
    diagonal and in the rows and columns of the ``dead (n_faults,)`` (zero) directions."""
    cos = np.clip(np.abs(unit.T @ unit), 0.0, 1.0)
    angles = np.degrees(np.arccos(cos))
    angles[dead, :] = 0.0
    angles[:, dead] = 0.0
    np.fill_diagonal(angles, 0.0)
    return angles


def isolability_index(sens: Sensitivity, *, faults: Names = None, window: Window = None) -> IsolabilityIndex:
    """``IsolabilityIndex`` of the faults ``faults`` (default every column of ``sens``) over the
    samples of ``window`` (t0, t1) s (default all)."""
    if faults is not None:
        sens = sens.take_faults(check_faults_names("faults", faults, sens.n_joints))
    s = stacked(sens, window)
    v = s.reshape(-1, s.shape[-1])
    norm = np.linalg.norm(v, axis=0)
    unit = v / np.where(norm > 0, norm, 1.0)[None, :]
    dead = norm <= 0
    angles = pairwise_angles(unit, dead)
    n = v.shape[1]
    if n < 2:
        angle, pair = (90.0 if n == 1 and not dead.all() else 0.0), None
    else:
        iu = np.triu_indices(n, 1)
        k = int(np.argmin(angles[iu]))
        i, j = iu[0][k], iu[1][k]
        angle, pair = float(angles[i, j]), (sens.fault_names[i], sens.fault_names[j])
    sv = np.linalg.svd(unit, compute_uv=False)
    condition = float(sv[0] / sv[-1]) if sv.size and sv[-1] > sv[0] * 1e-14 and not dead.any() else float("inf")
    return IsolabilityIndex(angle=angle, pair=pair, angles=angles, condition=condition)
