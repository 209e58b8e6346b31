"""Names, units, defaults and input checks of the sensitivity-matrix method.

The fault parameters (``fault_names``) are the columns of every sensitivity; the measured
outputs (``signal_names``) and the residuals (``residual_names``) of an output set its rows.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from jaxfdi._validation import as_float_array, check_names, check_range
from jaxfdi.core.diagnosis import GRIPPER, output_names
from jaxfdi.sim.params import check_outputs

DEFAULT_STEPS = 1500  # 1.5 s at the default 1 ms sample time: the move and the onset inside
DEFAULT_TOL = 1e-3  # signature threshold, relative to the column's largest entry

FAULT_UNITS = dict(A="", E="rad", G="m")

# a set of names: a sequence, or one comma-separated string ("A1,E1"); None: the default set
Names = str | Sequence[str] | None
# a time window (t0, t1) in s, t0 <= t < t1; None: every sample
Window = tuple[float, float] | None


def fault_names(n_joints: int) -> tuple[str, ...]:
    """The ``2J + 2`` fault parameters: actuators ``A1..AJ`` (k, dimensionless), encoder biases
    ``E1..EJ`` (rad), gripper biases ``Gx, Gy`` (m)."""
    return tuple(f"A{i + 1}" for i in range(n_joints)) + tuple(f"E{i + 1}" for i in range(n_joints)) + ("Gx", "Gy")


def fault_unit(name: str) -> str:
    """The unit of a fault parameter of ``fault_names`` (``""`` for the actuator level ``k``,
    ``"rad"`` for an encoder bias, ``"m"`` for a gripper bias)."""
    return FAULT_UNITS[name[0]]


def all_outputs(n_joints: int) -> tuple[str, ...]:
    """Every measurable output (``J + 1`` names): the encoders ``theta1..thetaJ`` and the gripper sensor."""
    return output_names(n_joints)


def residual_names(outputs: tuple[str, ...], n_joints: int) -> tuple[str, ...]:
    """The residuals of an output set: ``x_c1_i`` (V) per chosen encoder, ``r_gx, r_gy`` (m) with the gripper."""
    names = output_names(n_joints)
    rows = tuple(f"x_c1_{i + 1}" for i in range(n_joints) if names[i] in outputs)
    return rows + (("r_gx", "r_gy") if GRIPPER in outputs else ())


def signal_names(outputs: tuple[str, ...], n_joints: int) -> tuple[str, ...]:
    """The measured outputs of an output set: encoder readings ``theta_i`` (rad), ``X_gx, X_gy`` (m)."""
    names = output_names(n_joints)
    rows = tuple(names[i] for i in range(n_joints) if names[i] in outputs)
    return rows + (("X_gx", "X_gy") if GRIPPER in outputs else ())


def check_faults_names(name: str, faults: Names, n_joints: int) -> tuple[str, ...]:
    """A non-empty set of fault names (a list or a comma-separated string; ``None``: all), in
    ``fault_names`` order (``ValueError`` naming ``name``)."""
    known = fault_names(n_joints)
    return known if faults is None else check_names(name, faults, known, "fault")


def check_output_set(name: str, outputs: Names, n_joints: int) -> tuple[str, ...]:
    """An output set (``None``: every encoder and the gripper) as a tuple in ``output_names`` order."""
    if outputs is None:
        return output_names(n_joints)
    return check_outputs(name, outputs, n_joints)


def check_onset(onset: float) -> float:
    """A finite onset >= 0 s (``ValueError`` naming ``onset``)."""
    value = as_float_array("onset", onset, ())
    check_range("onset", value, 0.0, None, unit="s")
    return float(value)


def check_tol(tol: float) -> float:
    """A threshold in (0, 1) (``ValueError`` naming ``tol``)."""
    value = as_float_array("tol", tol, ())
    check_range("tol", value, 0.0, 1.0, lo_open=True, hi_open=True)
    return float(value)


def window_mask(t: ArrayLike, window: Window) -> np.ndarray:
    """(N,) bool: the samples of ``t (N,)`` s inside ``window = (t0, t1)`` s (``t0 <= t < t1``;
    ``None``: all). ``ValueError`` for a bad or empty window."""
    t = np.asarray(t)
    if window is None:
        return np.ones(t.shape, bool)
    w = as_float_array("window", window)
    if w.shape != (2,) or not w[0] < w[1]:
        raise ValueError(f"window must be (t0, t1) in s with t0 < t1, got {window!r}")
    mask = (t >= w[0]) & (t < w[1])
    if not mask.any():
        raise ValueError(f"window ({w[0]:g}, {w[1]:g}) s holds no sample of the run (t from 0 to {float(t[-1]):g} s)")
    return mask
