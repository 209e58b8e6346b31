"""The plant mismatch of ``sample_scenarios``: the real joints (decoupled servos or coupled arms)
drawn around the nominal model, per scenario and joint."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike

from jaxfdi._validation import check_range
from jaxfdi.dynamics import FIELDS as RIGID_FIELDS
from jaxfdi.dynamics import RigidArm, check_rigid, rigid_arm, with_payload

# the RigidArm fields that differ per scenario by the plant mismatch of sample_scenarios
RIGID_MISMATCH = ("masses", "inertia", "viscous", "coulomb", "torque_constant", "resistance", "back_emf")


def mismatched_rigid(base: RigidArm, n: int, factor: Callable[[], np.ndarray], gravity: ArrayLike | None = None) -> RigidArm:
    """``n`` coupled arms (leaves (n, J), gravity (n,)) from ``base`` (leaves (J,) or (n, J)):
    each field of ``RIGID_MISMATCH`` times ``factor()``, an (n, J) array of relative factors
    drawn once per field in that order; ``gravity`` (n,) m/s^2 replaces the base's."""
    leaves = {k: np.broadcast_to(np.asarray(getattr(base, k), np.float64), (n, base.n_joints)).copy() for k in RIGID_FIELDS if k != "gravity"}
    leaves["gravity"] = np.broadcast_to(np.asarray(base.gravity if gravity is None else gravity, np.float64), (n,)).copy()
    for k in RIGID_MISMATCH:
        leaves[k] = leaves[k] * factor()
    leaves["com"] = np.minimum(leaves["com"], leaves["lengths"])  # a payload at the tip may put it there
    return RigidArm(**leaves, substeps=base.substeps)


def mismatched_plant(
    rng: np.random.Generator, n: int, n_joints: int, mismatch: float, plant: str, tau: ArrayLike, gain: ArrayLike, rigid: RigidArm | None, payload: float
) -> dict:
    """The real plants of ``sample_scenarios`` as ``make_scenarios`` arguments: ``tau`` (s) and
    ``gain`` (rad/s/V) of the servos, or ``plant`` (n coupled arms carrying ``payload`` kg), each
    parameter times ``1 + U(-mismatch, mismatch)`` per scenario and joint."""
    rel = lambda: 1.0 + rng.uniform(-mismatch, mismatch, (n, n_joints))  # noqa: E731
    if plant not in ("servo", "rigid"):
        raise ValueError(f"plant must be 'servo' or 'rigid', got {plant!r}")
    if plant == "rigid":
        base = with_payload(check_rigid(rigid_arm() if rigid is None else rigid), payload)
        if base.n_joints != n_joints:
            raise ValueError(f"rigid has {base.n_joints} joints; the arm has {n_joints}")
        return dict(plant=mismatched_rigid(base, n, rel))
    check_range("payload", payload, 0.0, 0.0, unit="kg (only the rigid plant carries one)")
    return dict(tau=np.asarray(tau) * rel(), gain=np.asarray(gain) * rel())


def moved_centres(kind: dict, plant: str, com_mismatch: float, rng: np.random.Generator) -> RigidArm:
    """The coupled arms of ``kind`` (``mismatched_plant``'s) with every centre of mass times
    ``1 + U(-com_mismatch, com_mismatch)`` per scenario and joint, capped at the link's end."""
    check_range("com_mismatch", com_mismatch, 0.0, 0.9)
    if plant != "rigid":
        raise ValueError("com_mismatch is for the rigid plant (plant='rigid'): the servos have no centres of mass")
    arms = kind["plant"]
    com = np.asarray(arms.com) * (1.0 + rng.uniform(-com_mismatch, com_mismatch, np.shape(arms.com)))
    return dataclasses.replace(arms, com=np.minimum(com, np.asarray(arms.lengths)))
