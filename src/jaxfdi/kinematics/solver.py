"""The closed-form solver behind the exact kinematics (paper, section 4): candidate
configurations of the free joints (limits, folds, two-link inverse kinematics, sweep
samples), evaluated with ``where`` so a traced lock selects its case without a branch.

Two evaluations of the same candidates, in their own modules:
:func:`~jaxfdi.kinematics.enumeration.nearest_enumerated`, generic over 1 to 3 joints (one
target at a time, candidate families stacked), and
:func:`~jaxfdi.kinematics.arm3.nearest_arm3`, the 3-joint arm element-wise over arrays of
targets (what ``nearest_reachable`` runs; less work per target, the same answers up to
rounding). The chain geometry both use is in :mod:`jaxfdi.kinematics.geometry`. This module
picks between them for one target.
"""

from __future__ import annotations

import jax

from jaxfdi.kinematics.arm3 import nearest_arm3
from jaxfdi.kinematics.enumeration import nearest_enumerated
from jaxfdi.kinematics.geometry import NearestResult


def nearest_one(
    lengths: jax.Array,
    lo: jax.Array,
    hi: jax.Array,
    blocked: jax.Array,
    theta0: jax.Array,
    target: jax.Array,
    ref: jax.Array,
    tol: float,
    dtol: float | jax.Array,
) -> NearestResult:
    """The nearest reachable point of one target.

    Three joints: :func:`~jaxfdi.kinematics.arm3.nearest_arm3`; fewer:
    :func:`~jaxfdi.kinematics.enumeration.nearest_enumerated` (same answers).

    Args:
      lengths, lo, hi: (J,) link lengths in m, joint limits in rad.
      blocked, theta0, ref: (J,) bool lock, blocking angles and reference angles (rad).
      target: (2,) in m.
      tol, dtol: angle tolerance (rad) and distance tolerance (m), see
        :func:`~jaxfdi.kinematics.geometry.tolerances`.
    Returns:
      :class:`~jaxfdi.kinematics.geometry.NearestResult` with ``point (2,)`` m,
      ``theta (J,)`` rad, ``distance ()`` m, ``reachable ()`` bool.
    """
    if lengths.shape[0] != 3:
        return nearest_enumerated(lengths, lo, hi, blocked, theta0, target, ref, tol, dtol)
    return NearestResult(*nearest_arm3(lengths, lo, hi, blocked, theta0, target, ref, tol, dtol))
