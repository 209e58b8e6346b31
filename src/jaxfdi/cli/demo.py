"""``jaxfdi demo``: the embedded default batch, a table per fault matrix, and plots."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import numpy as np
from tqdm import tqdm

from jaxfdi import io, report
from jaxfdi.batching import take_rows
from jaxfdi.cli.progress import Bar
from jaxfdi.core.arm import Arm, forward_kinematics
from jaxfdi.core.diagnosis import output_names
from jaxfdi.core.faults import Lock, all_fault_matrices, fault_code, fault_label
from jaxfdi.sim.devices import backends_started, configure_cpu
from jaxfdi.sim.params import default_params, with_outputs
from jaxfdi.sim.run import run_chunked, simulate
from jaxfdi.sim.scenarios import first_fault_time, mixed_faults, sample_scenarios
from jaxfdi.viz.demo import plot_cases, plot_delay_histograms, plot_tip_paths

DEMO_FILES = ("summary.txt", "summary.json", "metrics.npz", "metrics_supervised.npz", "cases.png", "delay_histograms.png", "tip_paths.png")


def register(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="simulate the default batch (all 8 fault matrices) and report FDI performance",
        description=(
            "Simulates N scenarios (default 4096) cycling through all fault matrices, with random "
            "minimum-jerk moves inside the joint limits, fault onsets during the motion, 5 percent plant "
            "mismatch and sensor noise; prints a table per fault matrix and writes plots and results."
        ),
    )
    p.add_argument("--scenarios", type=int, default=4096, help="number of scenarios (default 4096)")
    p.add_argument("--steps", type=int, default=3000, help="horizon in samples of 1 ms (default 3000)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the batch (default 0)")
    p.add_argument("--out", type=Path, default=Path("jaxfdi_demo"), help="output folder (default ./jaxfdi_demo)")
    p.add_argument("--mismatch", type=float, default=0.05, help="relative plant/model mismatch (default 0.05)")
    p.add_argument("--encoder-noise", type=float, default=2e-4, help="encoder noise std in rad (default 2e-4)")
    p.add_argument("--chunks", type=int, default=4, help="chunks the batch is run in, for progress (default 4)")
    p.add_argument("--params", type=Path, default=None, help="gains/thresholds file from `jaxfdi tune` (default: built-in defaults)")
    p.add_argument("--no-plots", action="store_true", help="skip the plots")
    p.add_argument("--no-supervisor", action="store_true", help="FDI only: skip the fault-tolerant supervisor runs")
    p.add_argument(
        "--no-mixed", action="store_true", help="skip the mixed-fault table (actuator, encoder, gripper, clearing jam, double; gripper among the outputs)"
    )
    p.add_argument("--force", action="store_true", help="overwrite the results of an earlier demo in --out")
    p.set_defaults(func=run)


class Report:
    """The console report, kept to be written to summary.txt too."""

    def __init__(self):
        self.lines = []

    def __call__(self, text: str = "") -> None:
        print(text)
        self.lines.append(text)

    def text(self) -> str:
        return "\n".join(self.lines).lstrip("\n") + "\n"


def run(args: argparse.Namespace) -> int:
    if not backends_started():  # in-process callers (tests, notebooks) keep their layout
        configure_cpu()
    for flag in ("scenarios", "chunks", "steps"):
        if getattr(args, flag) < 1:
            raise ValueError(f"--{flag} must be >= 1, got {getattr(args, flag)}")
    params = io.load_params(args.params) if args.params else default_params()
    scen = sample_scenarios(args.scenarios, seed=args.seed, mismatch=args.mismatch, encoder_noise=args.encoder_noise)
    out = io.writable_folder(args.out, "--out")  # before the simulation, not after it
    earlier = sorted(p.name for p in out.iterdir() if p.name in DEMO_FILES)
    if earlier and not args.force:
        raise ValueError(f"--out {out} already holds demo results ({', '.join(earlier)}); pass --force to overwrite them, or pick another --out")
    say = Report()
    say(
        f"jaxfdi demo: {args.scenarios} scenarios x {args.steps} steps of {float(params.dt) * 1e3:g} ms on {len(jax.devices())} {jax.default_backend()} device(s)"
    )
    t0 = time.perf_counter()
    metrics, summary = fdi_section(args, scen, params, say)
    io.save_npz(out / "metrics.npz", fault=scen.fault, onset=scen.onset, **io.metrics_arrays(metrics))
    written = ["summary.txt", "summary.json", "metrics.npz"]
    sup_metrics = None
    if not args.no_supervisor:
        sup_metrics, outcome, totals = supervised_section(args, scen, params, metrics, bool(summary["notes"]), say)
        io.save_npz(out / "metrics_supervised.npz", fault=scen.fault, onset=scen.onset, **io.metrics_arrays(sup_metrics))
        summary.update(supervisor=outcome, supervisor_totals=totals)
        written.append("metrics_supervised.npz")
        if not args.no_mixed:
            summary["mixed"] = mixed_section(args, params, say)
    summary["seconds"] = time.perf_counter() - t0
    io.save_json(out / "summary.json", summary)
    io.save_text(out / "summary.txt", say.text())
    if not args.no_plots:
        written += plots(args, scen, params, metrics, sup_metrics, out)
    print(f"results and plots in {out}/ ({', '.join(written)})")
    return 0


def fdi_section(args, scen, params, say) -> tuple:
    """The plain FDI run and its table; returns ``(metrics, summary dict)``."""
    horizon = args.steps * float(params.dt)
    with Bar("FDI", "scen") as bar:
        metrics, first, rate = run_chunked(scen, args.chunks, progress=bar, params=params, n_steps=args.steps)
    rows = report.summary_by_fault(metrics, scen.fault)
    notes = report.horizon_notes(metrics, scen.fault, scen.onset, horizon)
    say("\nFault detection and isolation (supervisor off):")
    say(report.format_table(rows))
    for note in notes:
        say("note: " + note)
    fa = np.asarray(metrics.false_alarm)
    say(
        f"false alarms: {int(fa.sum())} of {fa.size} runs; first chunk with compile {first:.1f} s"
        + (f", then {rate:.3g} scenario-steps/s" if np.isfinite(rate) else "")
    )
    return metrics, dict(scenarios=args.scenarios, steps=args.steps, seed=args.seed, fdi=rows, notes=notes)


def supervised_section(args, scen, params, metrics, horizon_notes: bool, say) -> tuple:
    """The supervised run and its outcome table; returns ``(metrics, outcome rows, totals)``."""
    with Bar("supervised", "scen") as bar:
        sup_metrics, first, rate = run_chunked(scen, args.chunks, progress=bar, params=params, n_steps=args.steps, supervisor=True)
    outcome = report.outcome_by_fault(sup_metrics, scen.fault, plain_metrics=metrics)
    totals = report.outcome_totals(outcome)
    say("\nFault-tolerant positioning (supervisor on); outcome columns over the correctly isolated runs:")
    say(report.format_table(outcome, report.OUTCOME_COLUMNS))
    if horizon_notes:
        say(f"note: faulty = runs whose onset falls inside the {args.steps * float(params.dt):.2f} s horizon (see the notes above)")
    say(
        f"supervised: {totals['n_faulty']} faulty runs, {totals['n_isolated']} isolated (denominator of the outcome columns), "
        f"{totals['false_alarms']} false alarms ({totals['false_alarms_after_replan']} on healthy joints after a re-plan)"
    )
    ok = np.asarray(sup_metrics.detected & sup_metrics.isolation_correct)
    ex = np.asarray(sup_metrics.excess_error)[ok]
    share = lambda x: f"{np.mean(x):.2%}" if np.size(x) else "-"  # noqa: E731
    say(
        f"excess error <= 1 mm in {share(ex <= 1e-3)} of {ok.sum()} isolated scenarios; "
        f"alarm right in {share(np.asarray(sup_metrics.alarm_correct)[ok])}; first chunk with compile {first:.1f} s"
        + (f", then {rate:.3g} scenario-steps/s" if np.isfinite(rate) else "")
    )
    return sup_metrics, outcome, totals


def mixed_section(args, params, say) -> list[dict]:
    """The closed loop: a ``mixed_faults`` batch (1/64 of the scenarios per kind, at least 8)
    supervised with the gripper among the outputs, so that the diagnosis steers the
    supervisor; returns the table's rows (``report.outcome_by_kind``)."""
    per_kind = max(8, args.scenarios // 64)
    scen, kinds = mixed_faults(per_kind, seed=args.seed + 1, mismatch=args.mismatch, encoder_noise=args.encoder_noise)
    n_joints = np.shape(scen.fault)[-1]
    params = with_outputs(params, output_names(n_joints))
    with Bar("mixed faults", "scen") as bar:
        m, first, _ = run_chunked(scen, 1, progress=bar, params=params, n_steps=args.steps, supervisor=True)
    rows = report.outcome_by_kind(m, kinds, first_fault_time(scen))
    say(f"\nMixed faults, gripper among the outputs: the diagnosis steers the supervisor ({per_kind} runs per kind; compile and run {first:.1f} s):")
    say(report.format_table(rows, report.KIND_COLUMNS))
    return rows


def plots(args, scen, params, metrics, sup_metrics, out: Path) -> list[str]:
    """Cases (one per fault matrix), delay histograms and, with the supervisor, tip paths of
    single-joint faults (up to 3 recovered, 3 alarmed); returns the file names."""
    n_joints = np.shape(scen.fault)[-1]
    codes = fault_code(scen.fault)
    faults = all_fault_matrices(n_joints)
    picks = [int(np.argmax(codes == c)) for c in range(len(faults)) if np.any(codes == c)]
    paths = []
    if sup_metrics is not None:
        single = np.isin(codes, [2**j for j in range(n_joints)]) & np.asarray(sup_metrics.isolation_correct)
        alarmed = np.asarray(sup_metrics.alarm_unreachable)
        paths = list(np.where(single & ~alarmed)[0][:3]) + list(np.where(single & alarmed)[0][:3])
    written = []
    with tqdm(total=3, desc="plots", dynamic_ncols=True) as bar:
        cases = jax.tree_util.tree_map(lambda x: np.asarray(x)[picks + paths], scen)
        case_metrics, traj = simulate(cases, params=params, n_steps=args.steps, record=True, supervisor=sup_metrics is not None)
        titles = [f"K_D = diag({', '.join(f'{k:g}' for k in scen.fault[i])})  [{fault_label(scen.fault[i])}]" for i in picks]
        first = np.arange(len(picks))
        plot_cases(
            take_rows(traj, first),
            take_rows(case_metrics, first),
            params.detector.threshold,
            titles,
            out / "cases.png",
            onsets=np.where(np.any(np.asarray(scen.fault)[picks] > 0, axis=-1), np.asarray(scen.onset)[picks], np.nan),
        )
        written.append("cases.png")
        bar.update()
        delays = {fault_label(faults[c]): np.asarray(metrics.detection_delay)[(codes == c) & np.asarray(metrics.detected)] * 1e3 for c in range(1, len(faults))}
        plot_delay_histograms(delays, out / "delay_histograms.png")
        written.append("delay_histograms.png")
        bar.update()
        if paths:
            traj_p = take_rows(traj, np.arange(len(picks), len(picks) + len(paths)))
            theta0 = np.asarray(sup_metrics.theta0_true)
            locks = [Lock(scen.fault[i] >= 1, np.nan_to_num(theta0[i])) for i in paths]
            targets = np.asarray(forward_kinematics(Arm(), scen.theta_goal[paths]))
            titles_p = [
                f"{fault_label(scen.fault[i])} blocked at {np.nanmax(theta0[i]):.2f} rad: "
                + ("alarm, nearest point" if sup_metrics.alarm_unreachable[i] else "recovered")
                + f"\nfinal error {float(sup_metrics.final_tip_error[i]) * 1e3:.1f} mm (optimal {float(sup_metrics.optimal_tip_error[i]) * 1e3:.1f})"
                for i in paths
            ]
            plot_tip_paths(Arm(), traj_p, targets, locks, titles_p, out / "tip_paths.png")
            written.append("tip_paths.png")
        bar.update()
    return written
