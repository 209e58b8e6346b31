"""``jaxfdi demo``: the embedded default batch, a table per fault matrix, and plots."""

from __future__ import annotations

import argparse
import time
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="simulate the default batch (all 8 fault matrices) and report FDI performance",
        description=(
            "Simulates N scenarios (default 4096) cycling through all fault matrices, with random "
            "minimum-jerk moves inside the joint limits, fault onsets during the motion, 5 %% plant "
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
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from .parallel import configure_cpu

    configure_cpu()
    import jax
    import numpy as np
    from tqdm import tqdm

    from . import io, report
    from .faults import all_fault_matrices, fault_code, fault_label
    from .scenarios import sample_scenarios
    from .simulate import default_params, simulate

    if args.scenarios < 1:
        raise ValueError(f"--scenarios must be >= 1, got {args.scenarios}")
    if args.chunks < 1:
        raise ValueError(f"--chunks must be >= 1, got {args.chunks}")
    params = io.load_params(args.params) if args.params else default_params()
    scen = sample_scenarios(args.scenarios, seed=args.seed, mismatch=args.mismatch, encoder_noise=args.encoder_noise)
    n_chunks = min(args.chunks, args.scenarios)
    bounds = np.linspace(0, args.scenarios, n_chunks + 1).astype(int)
    take = lambda tree, a, b: jax.tree_util.tree_map(lambda x: np.asarray(x)[a:b], tree)  # noqa: E731

    print(f"jaxfdi demo: {args.scenarios} scenarios x {args.steps} steps of {float(params.dt) * 1e3:g} ms on {len(jax.devices())} {jax.default_backend()} device(s)")
    parts, t0 = [], time.perf_counter()
    sim_time = 0.0
    with tqdm(total=args.scenarios, unit="scen", desc="simulate", dynamic_ncols=True) as bar:
        for i, (a, b) in enumerate(zip(bounds[:-1], bounds[1:])):
            start = time.perf_counter()
            parts.append(jax.device_get(simulate(take(scen, a, b), params=params, n_steps=args.steps)))
            if i == 0:
                compile_and_first = time.perf_counter() - start
            else:
                sim_time += time.perf_counter() - start
            bar.update(b - a)
            bar.set_postfix(scen_steps_per_s=f"{(b - a) * args.steps / (time.perf_counter() - start):.3g}")
    metrics = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *parts)
    total = time.perf_counter() - t0

    rows = report.summary_by_fault(metrics, scen.fault)
    print()
    print(report.format_table(rows))
    fa = np.asarray(metrics.false_alarm)
    print(f"\nfalse alarms: {int(fa.sum())} of {fa.size} runs; simulation {total:.1f} s "
          f"(first chunk with compile {compile_and_first:.1f} s"
          + (f", then {(args.scenarios - bounds[1]) * args.steps / sim_time:.3g} scenario-steps/s" if sim_time > 0 else "") + ")")

    out = Path(args.out)
    io.save_npz(out / "metrics.npz", fault=scen.fault, onset=scen.onset, **io.metrics_arrays(metrics))
    io.save_json(out / "summary.json", dict(scenarios=args.scenarios, steps=args.steps, seed=args.seed, rows=rows, seconds=total))
    io.save_text(out / "summary.txt", report.format_table(rows) + "\n")
    if not args.no_plots:
        from .plotting import plot_cases, plot_delay_histograms

        codes = fault_code(scen.fault)
        faults = all_fault_matrices(np.shape(scen.fault)[-1])
        picks = [int(np.argmax(codes == c)) for c in range(len(faults)) if np.any(codes == c)]
        with tqdm(total=2, desc="plots", dynamic_ncols=True) as bar:
            cases = jax.tree_util.tree_map(lambda x: np.asarray(x)[picks], scen)
            case_metrics, traj = simulate(cases, params=params, n_steps=args.steps, record=True)
            titles = [f"K_D = diag({', '.join(f'{k:g}' for k in scen.fault[i])})  [{fault_label(scen.fault[i])}]" for i in picks]
            plot_cases(traj, case_metrics, params.detector.threshold, titles, out / "cases.png", onsets=np.asarray(scen.onset)[picks])
            bar.update()
            delays = {fault_label(faults[c]): np.asarray(metrics.detection_delay)[(codes == c) & np.asarray(metrics.detected)] * 1e3 for c in range(1, len(faults))}
            plot_delay_histograms(delays, out / "delay_histograms.png")
            bar.update()
    print(f"results and plots in {out}/ (summary.txt, summary.json, metrics.npz" + ("" if args.no_plots else ", cases.png, delay_histograms.png") + ")")
    return 0
