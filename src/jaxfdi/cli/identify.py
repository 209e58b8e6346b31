"""``jaxfdi identify``: the nominal model (decoupled servos or the coupled arm) fitted to recorded
logs by gradients, written as a params file every command's ``--params`` reads."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

from jaxfdi import io
from jaxfdi.cli.progress import Bar
from jaxfdi.data import load_recordings
from jaxfdi.identify import DEFAULT_SMOOTHING, DEFAULT_WINDOW, METHODS, fit_rigid, fit_servo
from jaxfdi.plants import PLANTS
from jaxfdi.sim.devices import backends_started, configure_cpu
from jaxfdi.sim.params import check_params, default_params


def register(sub) -> None:
    p = sub.add_parser(
        "identify",
        help="fit the nominal servo or rigid-arm model to recorded logs and write a params file",
        description=(
            "Loads the recordings (CSV, NPZ, ROS 2 bags or MCAP; files or folders, as one batch), holds out the last "
            "quarter for validation and fits the decoupled servos (tau, K, optionally an input offset: multiple shooting "
            "from the recorded commands) or the coupled rigid arm (masses, centres of mass, inertias, armature, friction, "
            "motor constants: inverse dynamics on smoothed derivatives of the angles) by gradients (L-BFGS). Prints the "
            "estimates with their standard errors, the validation error and the parameter combinations the data do not "
            "identify; writes a params file (the identified model as the observer's nominal model, the report under "
            "'identification') for jaxfdi.io.load_params and every command's --params."
        ),
    )
    p.add_argument("logs", nargs="+", metavar="LOGS", help="recordings: files, bag folders or folders of them (docs/recordings.md)")
    p.add_argument("--plant", choices=PLANTS, default="servo", help="the model to fit: decoupled servos or the coupled rigid arm (default servo)")
    p.add_argument("--out", default="jaxfdi_identified.json", metavar="FILE", help="params file to write (default ./jaxfdi_identified.json)")
    p.add_argument("--params", default=None, metavar="FILE", help="params file whose nominal model is replaced (default: the built-in defaults)")
    p.add_argument("--dt", type=float, default=None, help="grid step of the recordings in s (default: --params' dt, else their own)")
    p.add_argument("--validation", type=float, default=0.25, help="fraction of the recordings held out, the last ones (default 0.25)")
    p.add_argument("--offset", action="store_true", help="servo: also fit an input offset per joint (V; kept in the report, not the model)")
    p.add_argument("--window", type=float, default=DEFAULT_WINDOW, help=f"servo: shooting window in s (default {DEFAULT_WINDOW:g})")
    p.add_argument("--signal", choices=("tau", "u"), default=None, help="rigid: fit to the torques or the voltages (default: torques where recorded)")
    p.add_argument("--smoothing", type=float, default=DEFAULT_SMOOTHING, help=f"rigid: differentiator window in s (default {DEFAULT_SMOOTHING:g})")
    p.add_argument("--method", choices=METHODS, default="lbfgs", help="optimiser (default lbfgs)")
    p.add_argument("--max-evals", dest="max_evals", type=int, default=None, help="model evaluations at most (default 300 servo, 600 rigid)")
    p.add_argument("--json", action="store_true", help="print the report as JSON instead of the table")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def check_args(args: argparse.Namespace) -> None:
    """The flags' ranges, named as typed."""
    for flag, value in (("--window", args.window), ("--smoothing", args.smoothing), ("--dt", args.dt)):
        if value is not None and not value > 0:
            raise ValueError(f"{flag} must be > 0 s, got {value}")
    if not 0 <= args.validation < 1:
        raise ValueError(f"--validation must be a fraction in [0, 1), got {args.validation}")
    if args.max_evals is not None and args.max_evals < 1:
        raise ValueError(f"--max-evals must be >= 1, got {args.max_evals}")
    if args.plant == "servo" and args.signal is not None:
        raise ValueError("--signal is for --plant rigid (the servos are fitted to the commands u)")
    if args.plant == "rigid" and args.offset:
        raise ValueError("--offset is for --plant servo (the rigid arm has no input offset)")


def params_of(fit, plant: str, base, dt: float):
    """``SimParams`` with the identified model as the observer's nominal model: ``base``'s (the
    rest of it kept) or the defaults at the recordings' sample time."""
    model = fit.model() if plant == "servo" else fit.arm
    if base is None:
        n = len(fit.tau) if plant == "servo" else fit.arm.n_joints
        if n != 3:
            raise ValueError(f"the recordings have {n} joints; the built-in defaults are for 3: give --params with {n}")
        return default_params(dt, tau=fit.tau, gain=fit.gain) if plant == "servo" else default_params(dt, model=model)
    if abs(float(base.dt) - dt) > 1e-9 * dt:
        raise ValueError(f"--params has dt = {float(base.dt):g} s, the recordings {dt:g} s")
    params = dataclasses.replace(base, observer=dataclasses.replace(base.observer, model=model))
    check_params(params)
    return params


def run(args: argparse.Namespace) -> int:
    if not backends_started():  # in-process callers (tests, notebooks) keep their layout
        configure_cpu()
    check_args(args)
    base = io.load_params(args.params) if args.params else None
    dt = args.dt if args.dt is not None else (float(base.dt) if base is not None else None)
    io.writable_folder(Path(args.out).resolve().parent, "the folder of --out")
    rec = load_recordings(args.logs, dt=dt)
    n = np.shape(rec.y)[0]
    if not args.json:
        print(f"jaxfdi identify: {n} recording(s) of {rec.n_joints} joints every {rec.dt * 1e3:g} ms, {args.plant} model, {args.validation:g} held out")
    common = dict(validation=args.validation, method=args.method)
    if args.max_evals is not None:
        common["max_evals"] = args.max_evals
    with Bar("identify", "eval", enabled=not args.no_progress) as bar:
        if args.plant == "servo":
            fit = fit_servo(rec, window=args.window, offset=args.offset, progress=bar, **common)
        else:
            fit = fit_rigid(rec, signal=args.signal, smoothing=args.smoothing, progress=bar, **common)
    params = params_of(fit, args.plant, base, rec.dt)
    report = fit.as_dict()
    io.save_params(args.out, params, identification=report)
    if args.json:
        print(json.dumps(io.jsonable(report), indent=1))
    else:
        print(servo_table(fit) if args.plant == "servo" else rigid_table(fit))
        print(f"params written to {args.out} (use: jaxfdi replay LOGS --params {args.out})")
    return 0


def fmt(v, digits: int = 4) -> str:
    return "nan" if not np.isfinite(v) else f"{v:.{digits}g}"


def servo_table(fit) -> str:
    """The servo fit as text: per joint the estimates with their standard errors and errors."""
    u = fit.uncertainty
    se = dict(zip(u.names, u.std_error))
    lines = ["| joint | tau (s) | K (rad/s/V) | offset (V) | train RMS (rad) | validation RMS (rad) | simulated whole (rad) |", "|---|---|---|---|---|---|---|"]
    for j in range(len(fit.tau)):
        c = f"{fit.offset[j]:.4g} +- {fmt(se[f'c{j + 1}'], 2)}" if f"c{j + 1}" in se else "-"
        lines.append(
            f"| {j + 1} | {fit.tau[j]:.5g} +- {fmt(se[f'tau{j + 1}'], 2)} | {fit.gain[j]:.5g} +- {fmt(se[f'K{j + 1}'], 2)} | {c} "
            f"| {fmt(fit.train_rms[j], 3)} | {fmt(fit.validation_rms[j], 3)} | {fmt(fit.simulation_rms[j], 3)} |"
        )
    m = fit.minimum
    lines.append(
        f"\n{m.evals} model evaluations, {m.iterations} iterations ({'converged' if m.converged else 'budget spent'}); windows of {fit.window} samples"
    )
    return "\n".join(lines + identifiability(u))


def identifiability(u) -> list[str]:
    out = [f"condition number of the scaled Gauss-Newton matrix: {u.condition:.3g}"]
    if u.null_directions:
        out.append("not identifiable from these recordings (relative changes that leave the fit unchanged):")
        out += [f"  {d}" for d in u.null_directions]
    return out


def rigid_table(fit) -> str:
    """The rigid fit as text: the fitted fields per joint, the errors, the base parameters."""
    n = fit.arm.n_joints
    lines = ["| field | " + " | ".join(f"joint {j + 1}" for j in range(n)) + " |", "|---" * (n + 1) + "|"]
    for f in fit.fields:
        lines.append(f"| {f} | " + " | ".join(f"{v:.4g}" for v in np.asarray(getattr(fit.arm, f))) + " |")
    unit = "N m" if fit.signal == "tau" else "V"
    for name, values in (
        ("train error (rel.)", fit.train_error),
        ("validation error (rel.)", fit.validation_error),
        (f"validation RMS ({unit})", fit.validation_rms),
    ):
        lines.append(f"| {name} | " + " | ".join(fmt(v, 3) for v in values) + " |")
    m = fit.minimum
    lines.append(
        f"\npredicting the {'torques' if fit.signal == 'tau' else 'voltages'}: validation RMS error {fmt(100 * fit.validation_total, 3)} % of the RMS signal; "
        f"{m.evals} model evaluations, {m.iterations} iterations ({'converged' if m.converged else 'budget spent'})"
    )
    lines.append(f"base parameters identified: {fit.base.rank} of {len(fit.base.names)} columns: " + "; ".join(fit.base.base))
    lines += ["not identifiable:"] + [f"  {x}" for x in fit.base.unidentifiable]
    return "\n".join(lines)
