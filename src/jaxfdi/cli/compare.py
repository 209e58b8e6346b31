"""``jaxfdi compare``: residual generators side by side on one held-out batch."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from jaxfdi import io
from jaxfdi.cli.progress import Bar
from jaxfdi.plants import PLANTS
from jaxfdi.residuals import check_generator_name, generator_class, generator_names
from jaxfdi.sim.devices import backends_started, configure_cpu
from jaxfdi.sim.params import default_params
from jaxfdi.tuning.compare import CompareConfig, compare_generators, format_comparison
from jaxfdi.viz.compare import comparison_figure
from jaxfdi.viz.figures import save_figure

DEFAULT_OUT = "jaxfdi_compare"


def register(sub) -> None:
    p = sub.add_parser(
        "compare",
        help="the paper's observer, the momentum observer, Kalman filter, IMM bank and parity relation side by side",
        description=(
            "Runs every residual generator (its default settings and thresholds, or a params file) on the same held-out batch "
            "(all fault matrices, 5 % mismatch, encoder noise, sensor faults for the diagnosis with the gripper) and prints "
            "detection, isolation, delays, false alarms, diagnosis accuracy, k_hat error and cost per step; writes the table, "
            "the numbers as JSON and a figure of delay against false-alarm rate as each generator's thresholds sweep."
        ),
    )
    p.add_argument(
        "--generators",
        default=None,
        metavar="NAMES",
        help=f"comma-separated generators at their defaults, among {','.join(generator_names())} (default: every one whose default model runs on --plant)",
    )
    p.add_argument(
        "--params", action="append", default=[], metavar="LABEL=FILE", help="also compare a params file (e.g. a tuned one) under LABEL; repeat for several"
    )
    p.add_argument("--plant", default="servo", choices=PLANTS, help="the real joints (default servo)")
    p.add_argument("--runs", type=int, default=1024, metavar="N", help="faulty runs, all fault matrices (default 1024)")
    p.add_argument("--fault-free", type=int, default=1024, metavar="N", help="fault-free runs (default 1024)")
    p.add_argument(
        "--sensor-runs", type=int, default=512, metavar="N", help="runs with a sensor fault, for the diagnosis with the gripper; 0: none (default 512)"
    )
    p.add_argument("--curve-runs", type=int, default=256, metavar="N", help="faulty runs recorded for the delay / false-alarm curve; 0: none (default 256)")
    p.add_argument("--steps", type=int, default=3000, metavar="N", help="horizon in samples of 1 ms (default 3000)")
    p.add_argument("--seed", type=int, default=12345, help="seed of the held-out batch (default 12345)")
    p.add_argument("--out", default=DEFAULT_OUT, metavar="DIR", help=f"folder of compare.md, compare.json and compare.png (default {DEFAULT_OUT})")
    p.add_argument("--no-figure", action="store_true", help="write no figure")
    p.add_argument("--no-timing", action="store_true", help="skip the cost-per-step measurement")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def candidates_of(args: argparse.Namespace) -> dict:
    """``{label: SimParams}`` from the generator names and the params files."""
    out = {}
    if args.generators is None:  # those whose default nominal model suits the plant (the rigid one needs the coupled arm)
        names = [g for g in generator_names() if args.plant == "rigid" or generator_class(g).default_model == args.plant]
    else:
        names = [g.strip() for g in args.generators.split(",") if g.strip()]
    for name in names:
        try:
            out[check_generator_name(name)] = default_params(generator=name)
        except ValueError as exc:
            raise ValueError(f"--generators: {exc}") from exc
    for item in args.params:
        label, sep, path = item.partition("=")
        if not sep or not label.strip() or not path.strip():
            raise ValueError(f"--params must look like LABEL=FILE, got {item!r}")
        if label.strip() in out:
            raise ValueError(f"--params: the label {label.strip()!r} is used twice")
        out[label.strip()] = io.load_params(path.strip())
    if not out:
        raise ValueError("nothing to compare: give --generators and/or --params")
    return out


def run(args: argparse.Namespace) -> int:
    if not backends_started():  # in-process callers (tests, notebooks) keep their layout
        configure_cpu()
    config = CompareConfig(
        plant=args.plant, n_faulty=args.runs, n_fault_free=args.fault_free, n_sensor=args.sensor_runs, n_roc=args.curve_runs, n_steps=args.steps, seed=args.seed
    )
    candidates = candidates_of(args)
    out = Path(args.out)
    io.writable_folder(out.resolve().parent, "the folder of --out")
    print(
        f"jaxfdi compare: {len(candidates)} candidates on {config.n_faulty} faulty + {config.n_fault_free} fault-free"
        f" + {config.n_sensor} sensor-fault runs x {config.n_steps} steps ({config.plant} plant)"
    )
    with Bar("compare", "candidate", enabled=not args.no_progress) as bar:
        result = compare_generators(candidates, config, progress=bar, timing=not args.no_timing)
    table = format_comparison(result)
    print(table)
    out.mkdir(parents=True, exist_ok=True)
    io.save_json(out / "compare.json", dict(result, config=dataclasses.asdict(config)))
    io.save_text(out / "compare.md", table + "\n")
    written = [out / "compare.md", out / "compare.json"]
    if not args.no_figure and config.n_roc:
        written.append(save_figure(comparison_figure(result), out / "compare.png"))
    print("written: " + ", ".join(str(w) for w in written))
    return 0
