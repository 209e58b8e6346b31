"""Residual generators side by side: the paper's model-following observer against the momentum
observer, a per-joint Kalman filter, a healthy/blocked IMM bank and the servo parity relation,
on one held-out batch, at their defaults and after the same gradient tuning at an equal budget.

1. The shipped default thresholds of every generator (each ``jaxfdi.residuals`` class's ``threshold``)
   re-calibrated: the ``1 - alpha_j`` quantile of ``--calibration-runs`` noisy fault-free runs
   (2.5e-4 false alarms per run, seed 0), as ``experiments/default_params.py`` does for the
   observer.
2. ``tune`` on every generator's own parameters (``tuning.GENERATOR_TRAINABLE``) with the same
   chance-constrained objective, minibatches and wall-clock ``--tune-budget``, then the same
   final calibration.
3. ``tuning.compare_generators`` on the decoupled servos (``--scenarios`` faulty runs over the
   7 fault matrices, as many fault-free, half as many sensor-fault runs diagnosed with the
   gripper; 5 % mismatch, encoder noise 2e-4 rad), defaults and tuned, with the delay /
   false-alarm curves; and on the coupled arm (gravity, coupling: mismatch to the servo model)
   at thresholds calibrated there, with the observer and the momentum observer also on the
   rigid model, and the generators tuned on the servos.

    python experiments/residual_comparison.py [--scenarios 2048] [--tune-budget 90] [--quick]

Writes ``experiments/results/residual_comparison/`` (``results.json``, ``table.md``, the tuned
params files ``tuned_<generator>.json``, ``servo.png`` and ``rigid.png``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import jaxfdi
from jaxfdi import tuning
from jaxfdi.residuals import detector_defaults
from jaxfdi.sim.devices import cpu_name
from jaxfdi.sim.params import with_values
from jaxfdi.viz import comparison_figure, save_figure

# the generators of the study: the five that run on the servo model (torque needs the rigid one)
GENERATORS = ("observer", "momentum", "kalman", "imm", "parity")
GENERATOR_DETECTORS = {g: detector_defaults(g) for g in GENERATORS}

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "experiments" / "results" / "residual_comparison"


def default_thresholds(defaults: dict, args) -> dict:
    """1. The shipped thresholds of every generator, re-calibrated."""
    out = {}
    for g, p in defaults.items():
        cal = tuning.calibrate_thresholds(p, n_runs=args.calibration_runs, n_steps=args.steps, seed=0)
        out[g] = dict(shipped=list(GENERATOR_DETECTORS[g]["threshold"]), calibrated=np.asarray(cal["threshold"]).tolist(), seconds=cal["seconds"])
        print(
            f"{g}: shipped h {GENERATOR_DETECTORS[g]['threshold']}, re-calibrated {np.round(cal['threshold'], 4).tolist()} ({cal['seconds']:.0f} s)", flush=True
        )
    return out


def tune_all(defaults: dict, args, out: Path) -> tuple[dict, dict]:
    """2. The same tuner on every generator, at an equal budget: ``(tuned params, summary)``."""
    tuned, summary = {}, {}
    for g, p in defaults.items():
        r = jaxfdi.tune(p, budget=args.tune_budget, iterations=1000, n_steps=args.steps, calibration_runs=args.calibration_runs)
        tuned[g] = r.params
        jaxfdi.io.save_params(out / f"tuned_{g}.json", r.params)
        values = {k: np.asarray(v).tolist() for k, v in tuning.current_values(r.params).items()}
        summary[g] = dict(iterations=len(r.history), seconds=r.seconds, values=values, threshold=np.asarray(r.params.detector.threshold).tolist())
        print(f"{g}: tuned in {len(r.history)} iterations, {r.seconds:.0f} s: {values}", flush=True)
    return tuned, summary


def servo_comparison(defaults: dict, tuned: dict, args, out: Path) -> dict:
    """3a. The decoupled servos: defaults and tuned side by side, with the figure."""
    n = args.scenarios
    config = tuning.CompareConfig(n_faulty=n, n_fault_free=n, n_sensor=n // 2, n_roc=min(256, n), n_steps=args.steps)
    servo = tuning.compare_generators({**{f"{g}, default": p for g, p in defaults.items()}, **{f"{g}, tuned": p for g, p in tuned.items()}}, config)
    title = "Decoupled servos: delay against false alarms as each generator's thresholds sweep (circles: calibrated h)"
    save_figure(comparison_figure(servo, title), out / "servo.png")
    return servo


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenarios", type=int, default=2048, help="faulty runs (and as many fault-free) of the servo batch; half of it on the coupled arm")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--calibration-runs", type=int, default=65536, help="fault-free runs of each threshold calibration (servos)")
    ap.add_argument("--rigid-calibration-runs", type=int, default=12000, help="fault-free runs of each calibration on the coupled arm")
    ap.add_argument("--tune-budget", type=float, default=90.0, help="wall-clock s of each generator's tuning (the same for all)")
    ap.add_argument("--quick", action="store_true", help="small sizes, for a smoke run")
    ap.add_argument("--rigid-only", action="store_true", help="redo only the coupled-arm comparison, from the tuned params files and servo results in --out")
    ap.add_argument("--out", type=Path, default=OUT, help=f"results folder (default {OUT.relative_to(ROOT)})")
    args = ap.parse_args()
    if args.quick:
        args.scenarios, args.steps, args.calibration_runs, args.rigid_calibration_runs, args.tune_budget = 64, 800, 12000, 3000, 8.0
    jaxfdi.configure_cpu()
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    results = dict(cpu=cpu_name(), scenarios=args.scenarios, steps=args.steps, tune_budget_s=args.tune_budget)

    defaults = {g: jaxfdi.default_params(generator=g) for g in GENERATORS}
    if args.rigid_only:  # steps 1, 2 and 3a from an earlier run in --out
        old = jaxfdi.io.read_json(out / "results.json", "results file")
        results |= {k: old[k] for k in ("default_thresholds", "tuning", "servo")}
        tuned = {g: jaxfdi.io.load_params(out / f"tuned_{g}.json") for g in GENERATORS}
    else:
        results["default_thresholds"] = default_thresholds(defaults, args)
        tuned, results["tuning"] = tune_all(defaults, args, out)
        results["servo"] = servo_comparison(defaults, tuned, args, out)
    servo = results["servo"]

    # 3b. the coupled arm: thresholds calibrated there (same false-alarm target)
    rate = 2.5e-4 if args.rigid_calibration_runs >= 11999 else 1e-3
    rigid = {f"{g} (servo model)": p for g, p in defaults.items()}
    rigid |= {f"{g} (rigid model)": jaxfdi.default_params(generator=g, model="rigid") for g in ("observer", "momentum")}
    rigid |= {f"{g} tuned on the servos (servo model)": p for g, p in tuned.items()}
    for label, p in rigid.items():
        cal = tuning.calibrate_thresholds(p, false_alarm_rate=rate, n_runs=args.rigid_calibration_runs, n_steps=args.steps, seed=31, plant="rigid")
        rigid[label] = with_values(p, threshold=cal["threshold"])
    rigid_config = tuning.CompareConfig(
        plant="rigid",
        n_faulty=args.scenarios // 2,
        n_fault_free=args.scenarios // 2,
        n_sensor=args.scenarios // 4,
        n_roc=min(128, args.scenarios // 2),
        n_steps=args.steps,
    )
    coupled = tuning.compare_generators(rigid, rigid_config)
    results["rigid"] = coupled | dict(false_alarm_rate_target=rate)
    save_figure(comparison_figure(coupled, "Coupled arm, thresholds calibrated on it: delay against false alarms as the thresholds sweep"), out / "rigid.png")

    if args.rigid_only:
        results["seconds"], results["seconds_rigid_rerun"] = old["seconds"], time.perf_counter() - t0
    else:
        results["seconds"] = time.perf_counter() - t0
    text = [
        f"# Residual generators side by side ({cpu_name()})",
        "",
        f"## Decoupled servos: {args.scenarios} faulty + {args.scenarios} fault-free + {args.scenarios // 2} sensor-fault runs x {args.steps} steps",
        "",
        tuning.format_comparison(servo),
        "",
        f"## Coupled arm, thresholds calibrated on it for {rate:g} false alarms per run: {args.scenarios // 2} faulty + {args.scenarios // 2} fault-free runs",
        "",
        tuning.format_comparison(coupled),
    ]
    jaxfdi.io.save_text(out / "table.md", "\n".join(text) + "\n")
    jaxfdi.io.save_json(out / "results.json", results)
    print("\n".join(text))
    print(f"\nwritten {out} in {results['seconds']:.0f} s")


if __name__ == "__main__":
    main()
