"""A structural model of the arm and its FDI structure (paper section 5, fig. 2 and fig. 6),
analysed with the Fault Diagnosis Toolbox (PyPI ``faultdiagnosistoolbox``, Frisk, Krysander
and Jung) and, independently, by hand in plain numpy.

The model (docs/model.md, "Actuators", "Sensors", "FDI structure"), joint ``i = 1..3``:

* ``dyn_i``:   ``omega_i' = (-omega_i + K_i u_i) / tau_i``, actuator (blocking) fault ``f_Ai``;
* ``kin_i``:   ``theta_i' = omega_i``;
* ``Dtheta_i``, ``Domega_i``: the differential constraints ``dtheta_i = d/dt theta_i``,
  ``domega_i = d/dt omega_i`` (the toolbox's ``DiffConstraint``; the derivatives are unknowns);
* ``enc_i``:   ``y_i = theta_i + f_Ei`` (encoder fault ``f_Ei``);

and, with the gripper sensor (fig. 6), ``grip_x``, ``grip_y``: ``X_g = T(theta_1, theta_2,
theta_3) + f_G`` (forward kinematics, both components; ``f_G`` a bias of any direction, so the
one fault variable enters both equations). Known: ``u_i``, ``y_i`` (and ``X_g``); unknown:
``theta_i, omega_i, dtheta_i, domega_i``. The joints are the paper's independent servos (the
FDI model, option (a)); the rigid-body coupling is model mismatch, not structure.

The observer (model-following structure, ``x_c1,i = K_R (y_i - theta_m,i) + K_I q_i`` on a
nominal model driven by ``u_i + x_c1,i``) is a residual generator, not a part of the plant
model: structurally, ``x_c1,i`` is the MSO set ``{dyn_i, kin_i, Dtheta_i, Domega_i, enc_i}``
(joint ``i``'s model in integral causality, compared with ``y_i``).

Isolability convention here: ``iso[i, j]`` True when faults ``i`` and ``j`` are isolable
*from each other* (both ways), an undetectable fault is isolable from nothing, the diagonal is
False. The toolbox's ``IsolabilityAnalysis`` returns ``im`` with ``im[i, j] = 1`` when fault
``i`` is **not** isolable from fault ``j`` (its code sets ``im[j, i] = 0`` when ``f_j`` is
still detectable with every equation of ``f_i`` removed: a test sensitive to ``f_j`` and not to
``f_i``; the diagonal stays 1; its docstring's "im(i,j)=1 if fault i can be isolated from
fault j" says the opposite of what the code, version 0.12.5, computes). So
``toolbox_isolability = ~im & ~im.T``. On this model ``im`` is symmetric anyway over the faults
that have equations.

The hand version (``hand_signatures``) is the fault signature matrix of the minimal residual
set the project uses (``jaxfdi.core.diagnosis``): ``x_c1,i`` sensitive to ``{A_i, E_i}``, the
kinematic parity ``r_g = X_g - T(y)`` to ``{E_1, E_2, E_3, G}``; two faults are isolable when
both are detectable and their signature columns differ (single faults; a residual that stays
silent exonerates). On the full model the toolbox needs no exoneration: it finds more tests
(e.g. ``X_g`` against the model's ``theta_m,i`` and the other encoders, insensitive to
``E_i``); both give the same matrix. On the minimal set without exoneration
(``toolbox_isolability_minimal``), ``A_i`` is *not* isolable from ``E_i`` with the gripper
(every residual that fires on ``A_i`` also fires on ``E_i``), only ``E_i`` from ``A_i``: the
project's logic uses the silence of ``r_g`` to tell them apart.
"""

from __future__ import annotations

import numpy as np

FAULTS = ("A1", "A2", "A3", "E1", "E2", "E3", "G")
N_JOINTS = 3
CAUSALITIES = ("mixed", "int", "der")


# --- the model, by hand -------------------------------------------------------------------


def unknowns() -> tuple[str, ...]:
    """Unknown variables: ``theta_i, omega_i, dtheta_i, domega_i`` per joint."""
    return tuple(f"{v}{i}" for i in range(1, N_JOINTS + 1) for v in ("theta", "omega", "dtheta", "domega"))


def knowns(gripper: bool) -> tuple[str, ...]:
    """Known variables: commands ``u_i``, encoders ``y_i`` and (with the gripper) ``xg, yg``."""
    z = tuple(f"u{i}" for i in range(1, N_JOINTS + 1)) + tuple(f"y{i}" for i in range(1, N_JOINTS + 1))
    return z + (("xg", "yg") if gripper else ())


def fault_variables(gripper: bool) -> tuple[str, ...]:
    """The toolbox's fault variables (``fA1`` ...); ``fG`` only with the gripper."""
    return tuple("f" + f for f in FAULTS if gripper or f != "G")


def equations(gripper: bool) -> tuple[tuple[str, tuple[str, ...] | tuple[str, str, str]], ...]:
    """The model as ``(name, relation)``: a relation is the tuple of the variables the equation
    contains, or ``(derivative, variable, "diff")`` for a differential constraint."""
    eqs = []
    for i in range(1, N_JOINTS + 1):
        eqs += [
            (f"dyn{i}", (f"domega{i}", f"omega{i}", f"u{i}", f"fA{i}")),
            (f"kin{i}", (f"dtheta{i}", f"omega{i}")),
            (f"Dtheta{i}", (f"dtheta{i}", f"theta{i}", "diff")),
            (f"Domega{i}", (f"domega{i}", f"omega{i}", "diff")),
            (f"enc{i}", (f"y{i}", f"theta{i}", f"fE{i}")),
        ]
    if gripper:
        thetas = tuple(f"theta{i}" for i in range(1, N_JOINTS + 1))
        eqs += [("grip_x", ("xg", *thetas, "fG")), ("grip_y", ("yg", *thetas, "fG"))]
    return tuple(eqs)


def hand_incidence(gripper: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Incidence matrices ``(X, F, Z)`` (equations x unknowns / faults / knowns) in the toolbox's
    coding: 1 an algebraic occurrence, 3 the derivative and 2 the variable of a differential
    constraint."""
    x, f, z = unknowns(), fault_variables(gripper), knowns(gripper)
    eqs = equations(gripper)
    X = np.zeros((len(eqs), len(x)), dtype=np.int64)
    F = np.zeros((len(eqs), len(f)), dtype=np.int64)
    Z = np.zeros((len(eqs), len(z)), dtype=np.int64)
    for k, (_, rel) in enumerate(eqs):
        if rel[-1] == "diff":
            X[k, x.index(rel[0])], X[k, x.index(rel[1])] = 3, 2
            continue
        for v in rel:
            for names, M in ((x, X), (f, F), (z, Z)):
                if v in names:
                    M[k, names.index(v)] = 1
    return X, F, Z


def equation_index(gripper: bool, names) -> np.ndarray:
    """Row indices of the named equations."""
    all_names = [n for n, _ in equations(gripper)]
    return np.array([all_names.index(n) for n in names], dtype=np.int64)


def residual_equations(gripper: bool) -> tuple[tuple[str, tuple[str, ...]], ...]:
    """The minimal residual set as ``(residual, equation names)``: ``xc1_i`` (the observer of
    joint ``i``) and, with the gripper, ``r_g`` (``X_g - T(y)``, both components)."""
    res = [(f"xc1_{i}", (f"dyn{i}", f"kin{i}", f"Dtheta{i}", f"Domega{i}", f"enc{i}")) for i in range(1, N_JOINTS + 1)]
    if gripper:
        res.append(("r_g", ("grip_x", "grip_y") + tuple(f"enc{i}" for i in range(1, N_JOINTS + 1))))
    return tuple(res)


def hand_signatures(gripper: bool) -> tuple[tuple[str, ...], np.ndarray]:
    """Residual names and the bool fault signature matrix ``(n_res, 7)`` over ``FAULTS``, written
    down from the residuals' definitions (not from the incidence matrices): ``x_c1,i`` fires on
    ``A_i`` (the joint does not follow its model) and ``E_i`` (the model is corrected towards a
    wrong ``y_i``); ``r_g`` on every encoder and the gripper sensor, not on an actuator (a
    blocked joint is seen by the encoder and the gripper alike). Without the gripper ``G`` has
    no residual (undetectable, its column all False)."""
    sensitive = {f"xc1_{i}": {f"A{i}", f"E{i}"} for i in range(1, N_JOINTS + 1)}
    if gripper:
        sensitive["r_g"] = {"E1", "E2", "E3", "G"}
    names = tuple(sensitive)
    S = np.array([[f in sensitive[r] for f in FAULTS] for r in names], dtype=bool)
    return names, S


def isolability_from_signatures(S: np.ndarray, exoneration: bool = True) -> np.ndarray:
    """Pairwise isolability ``(nf, nf)`` of single faults from a bool signature matrix.

    ``exoneration=True``: faults ``i`` and ``j`` are isolable when both are detectable and
    their columns differ. ``exoneration=False`` (the toolbox's ``IsolabilityAnalysisFSM``,
    directional): ``i`` is isolable from ``j`` when a residual is sensitive to ``i`` and not to
    ``j``; returned symmetric (both ways). The diagonal is False."""
    S = np.asarray(S, dtype=bool)
    if exoneration:
        detectable = S.any(axis=0)
        differ = (S[:, :, None] != S[:, None, :]).any(axis=0)
        iso = differ & detectable[:, None] & detectable[None, :]
    else:
        one_way = (S[:, :, None] & ~S[:, None, :]).any(axis=0)
        iso = one_way & one_way.T
    np.fill_diagonal(iso, False)
    return iso


def hand_isolability(gripper: bool) -> np.ndarray:
    """``(7, 7)`` bool over ``FAULTS``: the isolability of ``hand_signatures`` (with exoneration)."""
    return isolability_from_signatures(hand_signatures(gripper)[1], exoneration=True)


# --- the toolbox ---------------------------------------------------------------------------


def toolbox_model(gripper: bool, *, split_gripper_fault: bool = False):
    """The model as a ``faultdiagnosistoolbox.DiagnosisModel`` (a ``'VarStruc'`` definition:
    each relation the list of its variables, differential constraints by ``DiffConstraint``).
    Raises ImportError without the toolbox.

    ``fG`` enters both gripper equations, which the toolbox's ``Lint`` reports as an error (it
    wants each fault in one equation); the analyses handle it (removing a fault's equations
    removes both). ``split_gripper_fault=True`` gives the Lint-clean variant with ``fGx`` in
    ``grip_x`` and ``fGy`` in ``grip_y`` (8 fault variables), to check that A/E do not depend on
    it."""
    import faultdiagnosistoolbox as fdt

    f = list(fault_variables(gripper))
    rels = [fdt.DiffConstraint(rel[0], rel[1]) if rel[-1] == "diff" else list(rel) for _, rel in equations(gripper)]
    if gripper and split_gripper_fault:
        f = [v for v in f if v != "fG"] + ["fGx", "fGy"]
        rels = [[("fG" + name[-1] if v == "fG" else v) for v in rel] if name.startswith("grip_") else rel for (name, _), rel in zip(equations(gripper), rels)]
    model_def = {"type": "VarStruc", "x": list(unknowns()), "f": f, "z": list(knowns(gripper)), "rels": rels}
    return fdt.DiagnosisModel(model_def, name="arm, encoders + gripper" if gripper else "arm, encoders")


def _pad(im_sub: np.ndarray, gripper: bool, fill) -> np.ndarray:
    """Embed a matrix over ``fault_variables(gripper)`` into ``(7, 7)`` over FAULTS."""
    idx = [FAULTS.index(f[1:]) for f in fault_variables(gripper)]
    out = np.full((len(FAULTS), len(FAULTS)), fill, dtype=im_sub.dtype)
    out[np.ix_(idx, idx)] = im_sub
    return out


def toolbox_im(gripper: bool, causality: str = "mixed") -> np.ndarray:
    """The toolbox's own isolability matrix over ``FAULTS`` (int, ``im[i, j] = 1``: fault ``i``
    not isolable from fault ``j``), ``DiagnosisModel.IsolabilityAnalysis(causality=...)``.
    Without the gripper, ``G`` (not in the model) is padded with 1 (isolable from nothing)."""
    im = np.asarray(toolbox_model(gripper).IsolabilityAnalysis(causality=causality), dtype=np.int64)
    return _pad(im, gripper, 1)


def toolbox_isolability(gripper: bool, causality: str = "mixed") -> np.ndarray:
    """``(7, 7)`` bool over ``FAULTS``, ``[i, j]`` True when faults ``i`` and ``j`` are isolable
    from each other (``~im & ~im.T`` of the toolbox's ``IsolabilityAnalysis`` on the full
    model; the toolbox's matrix is directional). Raises ImportError without the toolbox."""
    ok = toolbox_im(gripper, causality) == 0
    iso = ok & ok.T
    np.fill_diagonal(iso, False)
    return iso


def toolbox_signatures(gripper: bool) -> np.ndarray:
    """``DiagnosisModel.FSM`` of the minimal residual set's equation sets (bool, ``(n_res, 7)``)."""
    model = toolbox_model(gripper)
    sets = [equation_index(gripper, eqs) for _, eqs in residual_equations(gripper)]
    fsm = np.asarray(model.FSM(sets), dtype=bool)
    out = np.zeros((len(sets), len(FAULTS)), dtype=bool)
    out[:, [FAULTS.index(f[1:]) for f in fault_variables(gripper)]] = fsm
    return out


def toolbox_isolability_minimal(gripper: bool) -> np.ndarray:
    """Symmetric isolability of the minimal residual set without exoneration, from the
    toolbox's ``IsolabilityAnalysisArrs`` (directional ``im``, made ``~im & ~im.T``)."""
    model = toolbox_model(gripper)
    sets = [equation_index(gripper, eqs) for _, eqs in residual_equations(gripper)]
    ok = _pad(np.asarray(model.IsolabilityAnalysisArrs(sets), dtype=np.int64), gripper, 1) == 0
    iso = ok & ok.T
    np.fill_diagonal(iso, False)
    return iso


def toolbox_msos(gripper: bool) -> list[tuple[str, ...]]:
    """The model's MSO sets (``DiagnosisModel.MSO``) as tuples of equation names, sorted."""
    names = [n for n, _ in equations(gripper)]
    return sorted(tuple(sorted(names[k] for k in mso)) for mso in toolbox_model(gripper).MSO())
