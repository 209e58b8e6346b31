"""The paper's FDI structure on the coupled rigid-body arm (``jaxfdi.dynamics``) in a vertical plane.

Does the model-following observer, tuned on decoupled servos, survive a real arm whose joints
load each other through inertia, Coriolis forces, gravity and friction? One batch like the
demo's (``sample_scenarios``: all 8 fault matrices, onset during the move, 5 % mismatch of the
masses, inertias, friction and motor constants, encoder noise 2e-4 rad) on the coupled plant,
observed by

  (a) the paper's decoupled nominal servo model (coupling and gravity act as mismatch),
  (b) eq. 3 with the nominal nonlinear model (the FDI model integrates the nominal rigid arm
      driven by ``u + x_c1``),

each with the shipped (servo-tuned) gains at the shipped thresholds, then at thresholds
calibrated on fault-free runs of the coupled plant (same false-alarm target, 2.5e-4 per run);
and (a) with gains re-tuned on the coupled plant (``tune(plant="rigid")``, a short budget).
Per row: the detection / isolation table per fault matrix, false alarms on fault-free runs, and
the supervisor's outcomes. Then the shipped sweep ``sweeps/rigid_payload_gravity.toml``
(payload x gravity, observer (b)) with its figure.

    python experiments/coupled_dynamics.py [--scenarios 2048] [--tune-budget 150] [--quick]

Writes ``experiments/results/coupled/`` (``results.json``, ``table.txt``, the calibrated
observer-(b) params ``rigid_model_params.json`` that the sweep uses, and the sweep's results
and figure under ``sweep/``).
"""

from __future__ import annotations

import argparse
import shutil
import time
import tomllib
from pathlib import Path

import jax
import numpy as np

import jaxfdi
from jaxfdi import report, tuning
from jaxfdi.sim.devices import cpu_name
from jaxfdi.sim.params import with_values
from jaxfdi.viz import sweep_figures

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "experiments" / "results" / "coupled"
SWEEP = ROOT / "sweeps" / "rigid_payload_gravity.toml"


def evaluate(params, faulty, free, steps):
    """Plain FDI on the faulty and fault-free batches, and the supervised faulty batch."""
    plain = jax.device_get(jaxfdi.simulate(faulty, params=params, n_steps=steps))
    clean = jax.device_get(jaxfdi.simulate(free, params=params, n_steps=steps))
    supervised = jax.device_get(jaxfdi.simulate(faulty, params=params, n_steps=steps, supervisor=True))
    fault = np.asarray(faulty.fault)
    stats = tuning.hard_statistics(plain, clean)
    iso = np.asarray(supervised.isolation_correct)
    excess = np.asarray(supervised.final_tip_error) - np.asarray(supervised.optimal_tip_error)
    supervisor = dict(
        n_faulty=int(np.sum(supervised.faulty)),
        n_isolated=int(iso.sum()),
        recovered=float(np.mean(excess[iso] <= 1e-3)) if iso.any() else float("nan"),  # within 1 mm of the optimum
        alarm_correct=float(np.mean(np.asarray(supervised.alarm_correct)[iso])) if iso.any() else float("nan"),
        false_alarm_rate=float(np.mean(np.asarray(supervised.false_alarm))),
    )
    return dict(by_fault=report.summary_by_fault(plain, fault), hard=stats, supervisor=supervisor)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenarios", type=int, default=2048, help="faulty runs (and as many fault-free) of the held-out batch")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--calibration-runs", type=int, default=12000)
    ap.add_argument("--tune-budget", type=float, default=150.0, help="wall-clock s of the re-tuning on the coupled plant")
    ap.add_argument("--quick", action="store_true", help="small sizes, for a smoke run")
    ap.add_argument("--out", type=Path, default=OUT, help=f"results folder (default {OUT.relative_to(ROOT)})")
    args = ap.parse_args()
    out = args.out
    if args.quick:
        args.scenarios, args.steps, args.calibration_runs, args.tune_budget = 64, 600, 2999, 10.0
    jaxfdi.configure_cpu()
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rate = 2.5e-4 if args.calibration_runs >= 11999 else 1e-3
    faulty, free = tuning.evaluation_batches(args.scenarios, args.scenarios, seed=777, plant="rigid")
    shipped = jaxfdi.default_params()
    rows, results = {}, dict(cpu=cpu_name(), scenarios=args.scenarios, steps=args.steps, false_alarm_rate=rate)

    def calibrated(params, name):
        cal = tuning.calibrate_thresholds(params, false_alarm_rate=rate, n_runs=args.calibration_runs, n_steps=args.steps, seed=31, plant="rigid")
        results[f"calibration_{name}"] = {k: np.asarray(v).tolist() for k, v in cal.items()}
        return with_values(params, threshold=cal["threshold"])

    for model in ("servo", "rigid"):
        base = jaxfdi.default_params(model=model)
        tag = "(a) servo model" if model == "servo" else "(b) rigid model"
        rows[f"{tag}, shipped gains and thresholds"] = evaluate(base, faulty, free, args.steps)
        recal = calibrated(base, model)
        rows[f"{tag}, shipped gains, thresholds calibrated on the coupled plant"] = evaluate(recal, faulty, free, args.steps)
        if model == "rigid":  # the shipped sweep's gains (sweeps/rigid_payload_gravity.toml)
            jaxfdi.io.save_params(out / "rigid_model_params.json", recal)
    tuned = jaxfdi.tune(
        shipped, budget=args.tune_budget, iterations=400, batch_size=256, n_steps=args.steps, plant="rigid", calibration_runs=0, recalibrate_every=0
    )
    results["tuning"] = dict(
        iterations=len(tuned.history),
        seconds=tuned.seconds,
        k_r=np.asarray(tuned.params.observer.k_r).tolist(),
        k_i=np.asarray(tuned.params.observer.k_i).tolist(),
    )
    rows["(a) servo model, gains re-tuned on the coupled plant, thresholds calibrated on it"] = evaluate(
        calibrated(tuned.params, "retuned"), faulty, free, args.steps
    )
    results["rows"] = rows

    lines = [f"coupled arm in a vertical plane, {args.scenarios} faulty + {args.scenarios} fault-free held-out runs x {args.steps} steps; {cpu_name()}"]
    for name, r in rows.items():
        h, s = r["hard"], r["supervisor"]
        lines += [
            "",
            f"## {name}",
            f"false alarms on fault-free runs: {h['false_alarms_fault_free']}/{h['n_fault_free']}; isolation delay mean {h['isolation_delay_mean_ms']:.1f} ms, "
            f"p95 {h['isolation_delay_p95_ms']:.1f} ms; isolated {h['isolation_accuracy']:.1%}",
            f"supervisor (faulty runs): {s['n_isolated']}/{s['n_faulty']} isolated; of them {s['recovered']:.1%} end within 1 mm of the optimal point, "
            f"alarm correct {s['alarm_correct']:.1%}; false alarms {s['false_alarm_rate']:.1%} of runs",
            report.format_table(r["by_fault"]),
        ]
    jaxfdi.io.save_text(out / "table.txt", "\n".join(lines) + "\n")
    config = tomllib.loads(SWEEP.read_text())
    config["sweep"]["params_file"] = str(out / "rigid_model_params.json")
    if args.quick:
        config["sweep"] |= dict(samples=1, steps=args.steps)
    spec = jaxfdi.sweep.load_sweep(config)
    sweep_out = out / "sweep"
    shutil.rmtree(sweep_out, ignore_errors=True)  # its params were just recalibrated: a new sweep
    timing = jaxfdi.run_sweep(spec, sweep_out)
    merged = jaxfdi.merge_sweep(spec, sweep_out, plot=sweep_figures)
    results["sweep"] = dict(timing=timing, files={k: str(v) for k, v in merged.items() if k != "merge_s"})
    results["seconds"] = time.perf_counter() - t0
    jaxfdi.io.save_json(out / "results.json", results)
    print("\n".join(lines))
    print(f"\nwritten {out} in {results['seconds']:.0f} s")


if __name__ == "__main__":
    main()
