"""Output selection: the smallest set of measured outputs whose residual signatures isolate a
requested set of faults, ties broken by the largest isolability index (exhaustive over the
non-empty subsets of the outputs, ``X_g`` counting as one sensor)."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
from numpy.typing import DTypeLike

from jaxfdi.core.arm import Arm
from jaxfdi.sensitivity.names import DEFAULT_STEPS, DEFAULT_TOL, Names, Window, check_faults_names, check_tol
from jaxfdi.sensitivity.runs import Sensitivity, output_sensitivities
from jaxfdi.sensitivity.signature import IsolabilityIndex, ambiguous_pairs, isolability_index, signature_matrix, undetectable
from jaxfdi.sim.params import SimParams
from jaxfdi.sim.records import Scenario


@dataclasses.dataclass(frozen=True)
class Candidate:
    """One output set tried by ``select_outputs``: whether it isolates the faults, and its index
    (``angle`` in degrees, ``condition``), the ambiguous pairs and the undetectable faults."""

    outputs: tuple
    isolates: bool
    angle: float
    condition: float
    ambiguous: list
    undetectable: list


@dataclasses.dataclass(frozen=True)
class Selection:
    """The result of ``select_outputs``.

    outputs: the chosen output set (the smallest that isolates every requested fault; the
      largest index among those of that size).
    faults: the requested faults.
    signature: (n_res, n_faults) its signature matrix; residual_names: its rows.
    pairs: the fault/residual pairs of the chosen set (which residual responds to which fault).
    index: its ``IsolabilityIndex``.
    candidates: every output set tried, smallest first.
    """

    outputs: tuple
    faults: tuple
    signature: np.ndarray
    residual_names: tuple
    pairs: list
    index: IsolabilityIndex
    candidates: list


def candidate(subset: tuple[str, ...], sens: Sensitivity, faults: tuple[str, ...], tol: float, window: Window) -> Candidate:
    """The ``Candidate`` of output set ``subset`` for the fault columns ``faults`` of ``sens``."""
    s = sens.take_faults(faults)
    sig = signature_matrix(s, tol=tol, window=window)
    amb, dead = ambiguous_pairs(sig, faults), undetectable(sig, faults)
    idx = isolability_index(s, window=window)
    return Candidate(outputs=subset, isolates=not amb and not dead, angle=idx.angle, condition=idx.condition, ambiguous=amb, undetectable=dead)


def no_selection(cands: list[Candidate], faults: tuple[str, ...]) -> ValueError:
    """The error when no candidate isolates ``faults``: the faults no output set sees, else the
    ambiguity, and the closest candidate."""
    always = sorted(set.intersection(*(set(c.undetectable) for c in cands)), key=faults.index)
    why = (
        f"{', '.join(always)} {'leaves' if len(always) == 1 else 'leave'} no trace in any output along this run"
        if always
        else "some pair has the same signature in every output set"
    )
    best = min(cands, key=lambda c: (len(c.ambiguous) + len(c.undetectable), len(c.outputs)))
    return ValueError(
        f"faults: no set of measured outputs isolates {', '.join(faults)}: {why} "
        f"(closest: {'+'.join(best.outputs)}, ambiguous {best.ambiguous or 'none'}, undetectable {best.undetectable or 'none'})"
    )


def select_outputs(
    faults: Names = None,
    scenario: Scenario | None = None,
    *,
    sensitivities: dict[tuple[str, ...], Sensitivity] | None = None,
    arm: Arm | None = None,
    params: SimParams | None = None,
    n_steps: int = DEFAULT_STEPS,
    onset: float | None = None,
    tol: float = DEFAULT_TOL,
    window: Window = None,
    dtype: DTypeLike = jnp.float64,
) -> Selection:
    """The smallest set of measured outputs whose residual signatures isolate every requested
    fault (each detectable, and distinguishable from every other requested one), ties broken by
    the largest ``isolability_index`` angle; exhaustive over the non-empty subsets of
    ``output_names(J)`` (``X_g`` counts as one sensor).

    ``sensitivities``: the ``{output set: Sensitivity}`` of ``output_sensitivities`` (computed
    from ``scenario``, ``arm``, ``params``, ``n_steps``, ``onset`` s, ``dtype`` when not given);
    ``tol`` the signature threshold (``signature_matrix``), ``window`` (t0, t1) s the samples used.
    ``ValueError`` when no output set isolates them.
    """
    tol = check_tol(tol)
    if sensitivities is None:
        sensitivities = output_sensitivities(scenario, arm=arm, params=params, n_steps=n_steps, onset=onset, dtype=dtype)
    if not sensitivities:
        raise ValueError("sensitivities must hold at least one output set")
    n_joints = next(iter(sensitivities.values())).n_joints
    faults = check_faults_names("faults", faults, n_joints)
    cands = [candidate(subset, sens, faults, tol, window) for subset, sens in sensitivities.items()]
    cands.sort(key=lambda c: (len(c.outputs), -c.angle))
    good = [c for c in cands if c.isolates]
    if not good:
        raise no_selection(cands, faults)
    chosen = good[0]
    sens = sensitivities[chosen.outputs].take_faults(faults)
    sig = signature_matrix(sens, tol=tol, window=window)
    pairs = [(f, r) for j, f in enumerate(faults) for i, r in enumerate(sens.residual_names) if sig[i, j]]
    return Selection(
        outputs=chosen.outputs,
        faults=faults,
        signature=sig,
        residual_names=sens.residual_names,
        pairs=pairs,
        index=isolability_index(sens, window=window),
        candidates=cands,
    )
