"""``jaxfdi sensitivity``: the sensitivity matrix of paper section 5 for the default arm and a move.

Prints the fault signature table (residual rows, fault columns), the ambiguous and the
undetectable faults, the isolability index, and the smallest output set that isolates the
requested faults (``select_outputs``) with its fault/residual pairs; writes a heatmap. With
``--inject`` it also simulates that faulty run and puts the inverse-sensitivity estimate beside
the diagnosis of the threshold logic.
"""

from __future__ import annotations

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
from jaxfdi.sim.run import simulate
from jaxfdi.sim.types import default_params
from jaxfdi.viz.figures import save_figure
from jaxfdi.viz.sensitivity import signature_figure

DEFAULT_OUT = "jaxfdi_sensitivity"


def register(subparsers) -> None:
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


def parse_inject(items, n_joints: int) -> dict:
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


def table(sig, normalised, residual_names, fault_names) -> list[str]:
    """The signature table: ``X`` in the signature (with its normalised RMS), ``.`` not."""
    width = max(8, *(len(f) + 2 for f in fault_names))
    lines = [" " * 10 + "".join(f"{f:>{width}}" for f in fault_names)]
    for i, r in enumerate(residual_names):
        cells = "".join(f"{(f'X {normalised[i, j]:.2f}' if sig[i, j] else '.'):>{width}}" for j in range(len(fault_names)))
        lines.append(f"{r:<10}{cells}")
    return lines


def run(args) -> int:
    jax.config.update("jax_enable_x64", True)  # a one-shot command: full precision is cheap
    began = time.perf_counter()
    arm = Arm()
    n = arm.n_joints
    faults = sens_mod.check_faults_names("--faults", args.faults, n)
    outputs = sens_mod.check_output_set("--outputs", args.outputs, n)
    inject = parse_inject(args.inject, n)
    for name, theta in (("--start", args.start), ("--goal", args.goal)):
        if theta is not None and len(theta) != n:
            raise ValueError(f"{name} needs {n} joint angles, got {len(theta)}")
    if not args.no_plot:
        io.writable_folder(args.out, "--out")
    scenario = sens_mod.nominal_scenario(arm, args.start, args.goal, onset=args.onset, move_duration=args.duration)
    tol = sens_mod.check_tol(args.tol)
    names = sens_mod.all_outputs(n)
    subsets = sens_mod.output_sensitivities(scenario, arm=arm, n_steps=args.steps)
    sens = subsets[outputs].take_faults(faults)
    sig = sens_mod.signature_matrix(sens, tol=tol)
    norm = sens_mod.normalised_signature(sens)
    index = sens_mod.isolability_index(sens)
    result = {
        "faults": list(faults),
        "outputs": list(outputs),
        "residuals": list(sens.residual_names),
        "steps": args.steps,
        "onset": args.onset,
        "tol": tol,
        "measured": list(sens.output_names),
        "output_rms": sens_mod.output_rms(sens).tolist(),
        "rms": sens_mod.rms_matrix(sens).tolist(),
        "normalised": norm.tolist(),
        "signature": sig.astype(int).tolist(),
        "ambiguous_pairs": [list(p) for p in sens_mod.ambiguous_pairs(sig, faults)],
        "undetectable": sens_mod.undetectable(sig, faults),
        "isolable": sens_mod.isolable_faults(sig, faults),
        "index": {"angle_deg": index.angle, "pair": None if index.pair is None else list(index.pair), "condition": index.condition},
    }
    try:
        sel = sens_mod.select_outputs(faults, sensitivities=subsets, tol=tol)
        result["selection"] = {
            "outputs": list(sel.outputs),
            "residuals": list(sel.residual_names),
            "signature": sel.signature.astype(int).tolist(),
            "pairs": [list(p) for p in sel.pairs],
            "index": {"angle_deg": sel.index.angle, "pair": None if sel.index.pair is None else list(sel.index.pair), "condition": sel.index.condition},
        }
    except ValueError as exc:
        sel = None
        result["selection"] = {"error": str(exc)}
    if inject:
        faulty = sens_mod.with_faults(scenario, inject)
        params = default_params(outputs=outputs)
        metrics, traj = simulate(faulty, arm=arm, params=params, n_steps=args.steps, record=True, dtype=jnp.float64)
        est = sens_mod.inverse_sensitivity(sens, traj)
        code = int(np.asarray(metrics.diagnosis))
        result["inject"] = {
            "true": inject,
            "estimate": dict(zip(faults, np.asarray(est.estimate).tolist())),
            "fit_residual_rms": float(est.residual_rms),
            "deviation_rms": float(est.deviation_rms),
            "condition": est.condition,
            "diagnosis": class_names(n)[code],
            "diagnosis_time": float(np.asarray(metrics.diagnosis_time)),
        }
    figure = None
    if not args.no_plot:
        panels = [dict(normalised=norm, signature=sig, residual_names=sens.residual_names, fault_names=faults, title=f"outputs {'+'.join(outputs)}")]
        if sel is not None and sel.outputs != outputs:
            chosen = subsets[sel.outputs].take_faults(faults)
            panels.append(
                dict(
                    normalised=sens_mod.normalised_signature(chosen),
                    signature=sel.signature,
                    residual_names=chosen.residual_names,
                    fault_names=faults,
                    title=f"chosen: {'+'.join(sel.outputs)}",
                )
            )
        figure = str(save_figure(signature_figure(panels), Path(args.out) / "sensitivity.png"))
    result["figure"] = figure
    result["seconds"] = time.perf_counter() - began
    if args.json:
        print(json.dumps(tidy(result)))
        return 0
    print(f"fault signatures along the move, outputs {'+'.join(outputs)} (X: the residual responds; RMS / the fault's largest, threshold {tol:g}):")
    for line in table(sig, norm, sens.residual_names, faults):
        print("  " + line)
    amb = result["ambiguous_pairs"]
    print("ambiguous pairs: " + (", ".join(f"{a}/{b}" for a, b in amb) if amb else "none"))
    print("undetectable:    " + (", ".join(result["undetectable"]) or "none"))
    print("isolable:        " + (", ".join(result["isolable"]) or "none"))
    pair = "" if index.pair is None else f" ({index.pair[0]}/{index.pair[1]})"
    print(f"isolability index: smallest angle {index.angle:.1f} deg{pair}, condition {index.condition:.3g}")
    if sel is None:
        print(f"output selection: {result['selection']['error']}")
    else:
        print(
            f"smallest output set isolating {','.join(faults)}: {'+'.join(sel.outputs)} (of {2 ** len(names) - 1} sets; smallest angle {sel.index.angle:.1f} deg)"
        )
        by_fault = {}
        for f, r in sel.pairs:
            by_fault.setdefault(f, []).append(r)
        print("  pairs: " + "; ".join(f"{f}: {', '.join(rs)}" for f, rs in by_fault.items()))
    if inject:
        d = result["inject"]
        print("inverse sensitivity of the injected run (least squares over the run):")
        for f in faults:
            unit = sens_mod.fault_unit(f)
            print(f"  {f:<3} true {inject.get(f, 0.0):+.4g}  estimate {d['estimate'][f]:+.4g} {unit}".rstrip())
        print(f"  fit leaves {d['fit_residual_rms']:.3g} of {d['deviation_rms']:.3g} (RMS, in thresholds); threshold logic diagnosis: {d['diagnosis']}")
    if figure:
        print(f"wrote {figure}")
    print(f"took {result['seconds']:.1f} s")
    return 0
