"""``jaxfdi sensitivity``: the sensitivity matrix of paper section 5 for the default arm and a move.

Prints the fault signature table (residual rows, fault columns), the ambiguous and the
undetectable faults, the isolability index, and the smallest output set that isolates the
requested faults (``select_outputs``) with its fault/residual pairs; writes a heatmap. With
``--inject`` it also simulates that faulty run and puts the inverse-sensitivity estimate beside
the diagnosis of the threshold logic.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxfdi import io
from jaxfdi import sensitivity as sens_mod
from jaxfdi.cli.kinematics import tidy
from jaxfdi.core.arm import Arm
from jaxfdi.core.diagnosis import class_names
from jaxfdi.sim.params import default_params
from jaxfdi.sim.records import Scenario
from jaxfdi.sim.run import simulate
from jaxfdi.viz.figures import save_figure
from jaxfdi.viz.sensitivity import signature_figure

DEFAULT_OUT = "jaxfdi_sensitivity"


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``jaxfdi sensitivity`` to the command's ``subparsers``."""
    p = subparsers.add_parser(
        "sensitivity",
        help="sensitivity matrix, fault signatures, isolability and the output set that isolates the faults",
        description=(
            "Forward-mode sensitivities of the residuals (x_c1 per used encoder, the gripper parity r_g) to the fault parameters "
            "(actuators A1..AJ, encoder biases E1..EJ, gripper biases Gx, Gy) along a noise-free move of the default arm; "
            "the fault signature table, the ambiguous pairs, the isolability index and the smallest output set that isolates the faults."
        ),
    )
    p.add_argument("--faults", default=None, metavar="A1,E1,...", help="fault parameters (default: all, A1..A3,E1..E3,Gx,Gy)")
    p.add_argument("--outputs", default=None, metavar="theta1,...,gripper", help="measured outputs the FDI uses (default: theta1,theta2,theta3,gripper)")
    p.add_argument("--steps", type=int, default=sens_mod.DEFAULT_STEPS, metavar="N", help=f"horizon in samples of 1 ms (default {sens_mod.DEFAULT_STEPS})")
    p.add_argument("--onset", type=float, default=0.4, metavar="S", help="time from which every fault parameter acts, s (default 0.4, during the move)")
    p.add_argument("--start", nargs="+", type=float, metavar="THETA", help="start joint angles in rad (default 20 %% of each joint's range)")
    p.add_argument("--goal", nargs="+", type=float, metavar="THETA", help="goal joint angles in rad (default 70 %% of each joint's range)")
    p.add_argument("--duration", type=float, default=1.0, metavar="S", help="move duration, s (default 1.0, from t = 0.1 s)")
    p.add_argument(
        "--tol",
        type=float,
        default=sens_mod.DEFAULT_TOL,
        metavar="TOL",
        help=f"signature threshold relative to each fault's largest entry (default {sens_mod.DEFAULT_TOL:g})",
    )
    p.add_argument(
        "--inject",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="simulate this fault (e.g. E2=1e-3 rad, A1=1e-3, Gx=2e-3 m; repeat for several) and estimate it by inverse sensitivity",
    )
    p.add_argument("--out", default=DEFAULT_OUT, metavar="DIR", help=f"folder of the heatmap sensitivity.png (default {DEFAULT_OUT})")
    p.add_argument("--no-plot", action="store_true", help="write no figure")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def parse_inject(items: list[str], n_joints: int) -> dict[str, float]:
    """``["E2=1e-3", ...]`` -> ``{"E2": 0.001}`` (ValueError naming the option)."""
    known = sens_mod.fault_names(n_joints)
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep:
            raise ValueError(f"--inject must look like NAME=VALUE (e.g. E2=1e-3), got {item!r}")
        if name not in known:
            raise ValueError(f"--inject: unknown fault {name!r}; known: {', '.join(known)}")
        try:
            v = float(value)
        except ValueError:
            raise ValueError(f"--inject {name}: the value must be a number, got {value!r}") from None
        if not np.isfinite(v):
            raise ValueError(f"--inject {name}: the value must be finite, got {value!r}")
        if name in out:
            raise ValueError(f"--inject {name} given twice")
        out[name] = v
    return out


def table(sig: np.ndarray, normalised: np.ndarray, residual_names: tuple, fault_names: tuple) -> list[str]:
    """The signature table of ``sig (n_res, n_faults)`` bool: ``X`` in the signature (with its
    normalised RMS of ``normalised (n_res, n_faults)``), ``.`` not; one line per residual."""
    width = max(8, *(len(f) + 2 for f in fault_names))
    lines = [" " * 10 + "".join(f"{f:>{width}}" for f in fault_names)]
    for i, r in enumerate(residual_names):
        cells = "".join(f"{(f'X {normalised[i, j]:.2f}' if sig[i, j] else '.'):>{width}}" for j in range(len(fault_names)))
        lines.append(f"{r:<10}{cells}")
    return lines


@dataclasses.dataclass(frozen=True)
class Analysis:
    """The sensitivities of one ``jaxfdi sensitivity`` call: every output set (``subsets``), the
    requested set's ``Sensitivity`` over the requested faults, its signature (n_res, n_faults)
    bool, normalised RMS (n_res, n_faults) and isolability index."""

    faults: tuple
    outputs: tuple
    tol: float
    subsets: dict
    sens: sens_mod.Sensitivity
    signature: np.ndarray
    normalised: np.ndarray
    index: sens_mod.IsolabilityIndex


def checked_options(args: argparse.Namespace, n_joints: int) -> tuple[tuple, tuple, dict]:
    """``(faults, outputs, inject)`` from the options, and the start, goal and ``--out`` checked
    (``ValueError`` naming the option)."""
    faults = sens_mod.check_faults_names("--faults", args.faults, n_joints)
    outputs = sens_mod.check_output_set("--outputs", args.outputs, n_joints)
    inject = parse_inject(args.inject, n_joints)
    for name, theta in (("--start", args.start), ("--goal", args.goal)):
        if theta is not None and len(theta) != n_joints:
            raise ValueError(f"{name} needs {n_joints} joint angles, got {len(theta)}")
    if not args.no_plot:
        io.writable_folder(args.out, "--out")
    return faults, outputs, inject


def analyse(scenario: Scenario, arm: Arm, faults: tuple, outputs: tuple, tol: float, n_steps: int) -> Analysis:
    """The sensitivities of every output set along ``scenario`` (``n_steps`` samples) and the
    signature, normalised RMS and index of ``outputs`` over ``faults``."""
    subsets = sens_mod.output_sensitivities(scenario, arm=arm, n_steps=n_steps)
    sens = subsets[outputs].take_faults(faults)
    sig = sens_mod.signature_matrix(sens, tol=tol)
    norm = sens_mod.normalised_signature(sens)
    index = sens_mod.isolability_index(sens)
    return Analysis(faults, outputs, tol, subsets, sens, sig, norm, index)


def index_summary(index: sens_mod.IsolabilityIndex) -> dict:
    """An ``IsolabilityIndex`` as JSON: ``angle_deg`` (degrees), ``pair``, ``condition``."""
    return {"angle_deg": index.angle, "pair": None if index.pair is None else list(index.pair), "condition": index.condition}


def signature_summary(args: argparse.Namespace, an: Analysis) -> dict:
    """The result's signature part: names, settings, RMS tables (thresholds or rad, m per unit
    of each fault), the signature and what it isolates, the index."""
    sens, sig, faults = an.sens, an.signature, an.faults
    return {
        "faults": list(faults),
        "outputs": list(an.outputs),
        "residuals": list(sens.residual_names),
        "steps": args.steps,
        "onset": args.onset,
        "tol": an.tol,
        "measured": list(sens.output_names),
        "output_rms": sens_mod.output_rms(sens).tolist(),
        "rms": sens_mod.rms_matrix(sens).tolist(),
        "normalised": an.normalised.tolist(),
        "signature": sig.astype(int).tolist(),
        "ambiguous_pairs": [list(p) for p in sens_mod.ambiguous_pairs(sig, faults)],
        "undetectable": sens_mod.undetectable(sig, faults),
        "isolable": sens_mod.isolable_faults(sig, faults),
        "index": index_summary(an.index),
    }


def selection_summary(an: Analysis) -> tuple[sens_mod.Selection | None, dict]:
    """``select_outputs`` on the analysis' output sets: ``(selection or None, its JSON part)``
    (``{"error": ...}`` when no output set isolates the faults)."""
    try:
        sel = sens_mod.select_outputs(an.faults, sensitivities=an.subsets, tol=an.tol)
    except ValueError as exc:
        return None, {"error": str(exc)}
    return sel, {
        "outputs": list(sel.outputs),
        "residuals": list(sel.residual_names),
        "signature": sel.signature.astype(int).tolist(),
        "pairs": [list(p) for p in sel.pairs],
        "index": index_summary(sel.index),
    }


def inject_summary(scenario: Scenario, arm: Arm, inject: dict, n_steps: int, an: Analysis) -> dict:
    """Simulate ``scenario`` with the ``inject`` faults (k, rad, m) and estimate them by inverse
    sensitivity: the true and estimated values, the fit, the threshold logic's diagnosis (time in s)."""
    faulty = sens_mod.with_faults(scenario, inject)
    params = default_params(outputs=an.outputs)
    metrics, traj = simulate(faulty, arm=arm, params=params, n_steps=n_steps, record=True, dtype=jnp.float64)
    est = sens_mod.inverse_sensitivity(an.sens, traj)
    code = int(np.asarray(metrics.diagnosis))
    return {
        "true": inject,
        "estimate": dict(zip(an.faults, np.asarray(est.estimate).tolist())),
        "fit_residual_rms": float(est.residual_rms),
        "deviation_rms": float(est.deviation_rms),
        "condition": est.condition,
        "diagnosis": class_names(arm.n_joints)[code],
        "diagnosis_time": float(np.asarray(metrics.diagnosis_time)),
    }


def write_figure(out: str, an: Analysis, sel: sens_mod.Selection | None) -> str:
    """The heatmap ``out/sensitivity.png``: the requested output set, and the chosen one beside
    it when the selection picked another. Returns its path."""
    panels = [
        dict(
            normalised=an.normalised,
            signature=an.signature,
            residual_names=an.sens.residual_names,
            fault_names=an.faults,
            title=f"outputs {'+'.join(an.outputs)}",
        )
    ]
    if sel is not None and sel.outputs != an.outputs:
        chosen = an.subsets[sel.outputs].take_faults(an.faults)
        panels.append(
            dict(
                normalised=sens_mod.normalised_signature(chosen),
                signature=sel.signature,
                residual_names=chosen.residual_names,
                fault_names=an.faults,
                title=f"chosen: {'+'.join(sel.outputs)}",
            )
        )
    return str(save_figure(signature_figure(panels), Path(out) / "sensitivity.png"))


def print_signatures(result: dict, an: Analysis) -> None:
    """The signature table, the ambiguous, undetectable and isolable faults and the index."""
    print(f"fault signatures along the move, outputs {'+'.join(an.outputs)} (X: the residual responds; RMS / the fault's largest, threshold {an.tol:g}):")
    for line in table(an.signature, an.normalised, an.sens.residual_names, an.faults):
        print("  " + line)
    amb = result["ambiguous_pairs"]
    print("ambiguous pairs: " + (", ".join(f"{a}/{b}" for a, b in amb) if amb else "none"))
    print("undetectable:    " + (", ".join(result["undetectable"]) or "none"))
    print("isolable:        " + (", ".join(result["isolable"]) or "none"))
    index = an.index
    pair = "" if index.pair is None else f" ({index.pair[0]}/{index.pair[1]})"
    print(f"isolability index: smallest angle {index.angle:.1f} deg{pair}, condition {index.condition:.3g}")


def print_selection(result: dict, an: Analysis, sel: sens_mod.Selection | None) -> None:
    """The chosen output set and its fault/residual pairs, or why there is none."""
    if sel is None:
        print(f"output selection: {result['selection']['error']}")
        return
    n_sets = 2 ** len(sens_mod.all_outputs(an.sens.n_joints)) - 1
    print(f"smallest output set isolating {','.join(an.faults)}: {'+'.join(sel.outputs)} (of {n_sets} sets; smallest angle {sel.index.angle:.1f} deg)")
    by_fault = {}
    for f, r in sel.pairs:
        by_fault.setdefault(f, []).append(r)
    print("  pairs: " + "; ".join(f"{f}: {', '.join(rs)}" for f, rs in by_fault.items()))


def print_inject(result: dict, an: Analysis, inject: dict) -> None:
    """The injected and the estimated fault parameters, the fit and the diagnosis."""
    d = result["inject"]
    print("inverse sensitivity of the injected run (least squares over the run):")
    for f in an.faults:
        unit = sens_mod.fault_unit(f)
        print(f"  {f:<3} true {inject.get(f, 0.0):+.4g}  estimate {d['estimate'][f]:+.4g} {unit}".rstrip())
    print(f"  fit leaves {d['fit_residual_rms']:.3g} of {d['deviation_rms']:.3g} (RMS, in thresholds); threshold logic diagnosis: {d['diagnosis']}")


def run(args: argparse.Namespace) -> int:
    """``jaxfdi sensitivity``: analyse, select, optionally inject and estimate, draw, report."""
    jax.config.update("jax_enable_x64", True)  # a one-shot command: full precision is cheap
    began = time.perf_counter()
    arm = Arm()
    faults, outputs, inject = checked_options(args, arm.n_joints)
    scenario = sens_mod.nominal_scenario(arm, args.start, args.goal, onset=args.onset, move_duration=args.duration)
    tol = sens_mod.check_tol(args.tol)
    an = analyse(scenario, arm, faults, outputs, tol, args.steps)
    result = signature_summary(args, an)
    sel, result["selection"] = selection_summary(an)
    if inject:
        result["inject"] = inject_summary(scenario, arm, inject, args.steps, an)
    result["figure"] = None if args.no_plot else write_figure(args.out, an, sel)
    result["seconds"] = time.perf_counter() - began
    if args.json:
        print(json.dumps(tidy(result)))
        return 0
    print_signatures(result, an)
    print_selection(result, an, sel)
    if inject:
        print_inject(result, an, inject)
    if result["figure"]:
        print(f"wrote {result['figure']}")
    print(f"took {result['seconds']:.1f} s")
    return 0
