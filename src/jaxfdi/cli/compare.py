"""``jaxfdi compare``: residual generators side by side on one held-out batch."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

from jaxfdi import io
from jaxfdi.cli.progress import Bar
from jaxfdi.cli.stopping import GracefulStop, resume_command
from jaxfdi.plants import PLANTS
from jaxfdi.residuals import ObserverSettings, check_generator_name, generator_class, generator_names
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
    p.add_argument("--resume", action="store_true", help="continue a stopped comparison: the candidates in DIR/compare.partial.json are kept")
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


PARTIAL = "compare.partial.json"
PARTIAL_FORMAT = "jaxfdi-compare-partial-1"


def plain(obj):
    """``obj`` as JSON values that keep NaN (a partial file is read back by this module only)."""
    return json.loads(json.dumps(obj, default=lambda v: v.tolist() if isinstance(v, (np.ndarray, np.generic)) else str(v)))


def load_partial(path: Path, head: dict, candidates: dict, resume: bool) -> dict:
    """``{label: entry}`` of the candidates a stopped comparison in ``path`` finished (empty
    without a file); refused without ``--resume``, or when it holds another comparison."""
    if not path.exists():
        return {}
    if not resume:
        raise ValueError(f"{path} holds the candidates of a stopped comparison: continue it with --resume, or remove it to start over")
    try:
        data = json.loads(io.read_text(path, "partial comparison"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"partial comparison {path} is not valid JSON ({exc}); remove it to start over") from exc
    if not isinstance(data, dict) or data.get("format") != PARTIAL_FORMAT or data.get("head") != head:
        raise ValueError(f"{path} holds another comparison (other settings); remove it, or give the settings it was run with")
    done = {}
    for label, item in data.get("candidates", {}).items():
        if label not in candidates or item.get("params") != plain(io.params_to_dict(candidates[label])):
            raise ValueError(f"{path} holds the candidate {label!r} with other parameters; remove it, or give the candidates it was run with")
        done[label] = item["entry"]
    return done


def compare_each(candidates: dict, config: CompareConfig, done: dict, path: Path, timing: bool, head: dict, stop, progress) -> dict:
    """Compares the candidates not in ``done`` one at a time (the same held-out batches: they
    are a function of the config), adding each to ``done`` and to the partial file at
    ``path`` as it finishes; stops before the next one once ``stop()`` is True."""
    for label, params in candidates.items():
        if label not in done:
            if stop():
                break
            entry = compare_generators({label: params}, config, timing=timing)["candidates"][label]
            done[label] = plain(entry)
            items = {k: dict(params=plain(io.params_to_dict(candidates[k])), entry=v) for k, v in done.items()}
            io.save_text(path, json.dumps(dict(format=PARTIAL_FORMAT, head=head, candidates=items), indent=1))
        progress(len(done), len(candidates), dict(candidate=label))
    return done


def relative_costs(results: dict) -> None:
    """``cost_vs_observer`` of every candidate, as ``compare_generators`` sets it."""
    ref = next((r["ns_per_step"] for r in results.values() if r["generator"] == ObserverSettings.name and "ns_per_step" in r), None)
    if ref is not None:
        for r in results.values():
            r["cost_vs_observer"] = r["ns_per_step"] / ref


def run(args: argparse.Namespace) -> int:
    if not backends_started():  # in-process callers (tests, notebooks) keep their layout
        configure_cpu()
    config = CompareConfig(
        plant=args.plant, n_faulty=args.runs, n_fault_free=args.fault_free, n_sensor=args.sensor_runs, n_roc=args.curve_runs, n_steps=args.steps, seed=args.seed
    )
    candidates = candidates_of(args)
    out = Path(args.out)
    io.writable_folder(out, "the --out folder")
    head = plain(dict(config=dataclasses.asdict(config), timing=not args.no_timing))
    partial = out / PARTIAL
    done = load_partial(partial, head, candidates, args.resume)
    print(
        f"jaxfdi compare: {len(candidates)} candidates on {config.n_faulty} faulty + {config.n_fault_free} fault-free"
        f" + {config.n_sensor} sensor-fault runs x {config.n_steps} steps ({config.plant} plant)" + (f"; {len(done)} kept from {partial}" if done else "")
    )
    with GracefulStop("candidate") as stop, Bar("compare", "candidate", enabled=not args.no_progress) as bar:
        done = compare_each(candidates, config, done, partial, not args.no_timing, head, stop, bar)
    if len(done) < len(candidates):
        print(
            f"stopped by {stop.name}: {len(done)} of {len(candidates)} candidates compared, kept in {partial}; continue with: {resume_command(getattr(args, 'argv', []))}"
        )
        return stop.exit_status
    result = dict(config=dataclasses.asdict(config), candidates={label: done[label] for label in candidates})
    if not args.no_timing:
        relative_costs(result["candidates"])
    table = format_comparison(result)
    print(table)
    io.save_json(out / "compare.json", dict(result, config=dataclasses.asdict(config)))
    io.save_text(out / "compare.md", table + "\n")
    written = [out / "compare.md", out / "compare.json"]
    if not args.no_figure and config.n_roc:
        written.append(save_figure(comparison_figure(result), out / "compare.png"))
    partial.unlink(missing_ok=True)  # compare.json holds every candidate now
    print("written: " + ", ".join(str(w) for w in written))
    return 0
