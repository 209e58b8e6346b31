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

    python experiments/residual_comparison.py [--scenarios 2048] [--tune-budget 90] [--quick] [--resume]

Writes ``experiments/results/residual_comparison/`` (``results.json``, ``table.md``, the tuned
params files ``tuned_<generator>.json``, ``servo.png`` and ``rigid.png``). Each calibration,
tuning run and comparison is a step kept in ``OUT/steps`` once finished
(``jaxfdi.steps.StepStore``): a run stopped by Ctrl-C or SIGTERM (exit 130 / 143 after the
current step) or killed continues with ``--resume``. To redo some steps only (the coupled-arm
part after a change to it: ``rigid*``), remove their files from ``OUT/steps`` and resume. The
tuning budget is wall-clock time, so a step that runs again tunes to other numbers; a finished
step is read back exactly.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import numpy as np

import jaxfdi
from jaxfdi import tuning
from jaxfdi.cli.stopping import run_steps
from jaxfdi.residuals import detector_defaults
from jaxfdi.sim.devices import cpu_name
from jaxfdi.sim.params import with_values
from jaxfdi.viz import comparison_figure, save_figure

# the generators of the study: the five that run on the servo model (torque needs the rigid one)
GENERATORS = ("observer", "momentum", "kalman", "imm", "parity")
RIGID_MODEL = ("observer", "momentum")  # also run with the coupled arm as their model
QUICK = dict(scenarios=64, steps=800, calibration_runs=12000, rigid_calibration_runs=3000, rigid_false_alarm_rate=1e-3, tune_budget=8.0)

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "experiments" / "results" / "residual_comparison"


def default_thresholds(p, g: str, a) -> dict:
    """1. The shipped thresholds of generator ``g`` (params ``p``), re-calibrated."""
    shipped = list(detector_defaults(g)["threshold"])
    cal = tuning.calibrate_thresholds(p, false_alarm_rate=a.false_alarm_rate, n_runs=a.calibration_runs, n_steps=a.steps, seed=0)
    print(f"{g}: shipped h {shipped}, re-calibrated {np.round(cal['threshold'], 4).tolist()} ({cal['seconds']:.0f} s)", flush=True)
    return dict(shipped=shipped, calibrated=np.asarray(cal["threshold"]).tolist(), seconds=cal["seconds"])


def tune_one(p, g: str, a) -> dict:
    """2. The same tuner on generator ``g``, at the budget every generator gets: the tuned
    params (as their file holds them) and a summary."""
    r = jaxfdi.tune(
        p,
        budget=a.tune_budget,
        iterations=1000,
        n_steps=a.steps,
        false_alarm_rate=a.false_alarm_rate,
        calibration_runs=a.calibration_runs,
        recalibrate_runs=a.recalibrate_runs,
    )
    values = {k: np.asarray(v).tolist() for k, v in tuning.current_values(r.params).items()}
    print(f"{g}: tuned in {len(r.history)} iterations, {r.seconds:.0f} s: {values}", flush=True)
    summary = dict(iterations=len(r.history), seconds=r.seconds, values=values, threshold=np.asarray(r.params.detector.threshold).tolist())
    return dict(params=jaxfdi.io.params_to_dict(r.params), summary=summary)


def servo_config(a) -> tuning.CompareConfig:
    n = a.scenarios
    return tuning.CompareConfig(n_faulty=n, n_fault_free=n, n_sensor=n // 2, n_roc=min(256, n), n_steps=a.steps)


def rigid_config(a) -> tuning.CompareConfig:
    n = a.scenarios // 2
    return tuning.CompareConfig(plant="rigid", n_faulty=n, n_fault_free=n, n_sensor=n // 2, n_roc=min(128, n), n_steps=a.steps)


def compare(candidates: dict, config: tuning.CompareConfig, where: str) -> dict:
    print(f"comparing {len(candidates)} candidates on {where}: {config.n_faulty} faulty + {config.n_fault_free} fault-free runs", flush=True)
    return tuning.compare_generators(candidates, config)


def check_options(a) -> None:
    """Every option before any work: a ``ValueError`` naming it and its range."""
    unknown = [g for g in a.generators if g not in GENERATORS]
    if unknown or not a.generators or len(set(a.generators)) < len(a.generators):
        raise ValueError(f"--generators: give distinct names among {', '.join(GENERATORS)}, got {','.join(a.generators)!r}")
    for name in ("scenarios", "steps"):
        if getattr(a, name) < 4:
            raise ValueError(f"--{name} must be at least 4, got {getattr(a, name)}")
    if not a.tune_budget > 0:
        raise ValueError(f"--tune-budget must be > 0 s, got {a.tune_budget}")
    for prefix in ("", "rigid_"):
        rate = tuning.check_false_alarm_rate(getattr(a, f"{prefix}false_alarm_rate"))
        need = tuning.min_calibration_runs(rate, 3)
        for runs in (f"{prefix}calibration_runs",) + (() if prefix else ("recalibrate_runs",)):
            if getattr(a, runs) < need:
                raise ValueError(f"--{runs.replace('_', '-')} must be at least {need} for a false-alarm rate of {rate:g}, got {getattr(a, runs)}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenarios", type=int, default=2048, help="faulty runs (and as many fault-free) of the servo batch; half of it on the coupled arm")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--calibration-runs", type=int, default=65536, help="fault-free runs of each threshold calibration (servos)")
    ap.add_argument("--recalibrate-runs", type=int, default=24000, help="fault-free runs of the tuner's re-calibrations (its budget counts them)")
    ap.add_argument("--rigid-calibration-runs", type=int, default=12000, help="fault-free runs of each calibration on the coupled arm")
    ap.add_argument("--false-alarm-rate", type=float, default=2.5e-4, help="target false alarms per fault-free run of the servo calibrations and the tuning")
    ap.add_argument("--rigid-false-alarm-rate", type=float, default=2.5e-4, help="the same for the coupled-arm calibrations")
    ap.add_argument("--tune-budget", type=float, default=90.0, help="wall-clock s of each generator's tuning (the same for all)")
    ap.add_argument("--generators", default=",".join(GENERATORS), help=f"comma-separated subset of {', '.join(GENERATORS)}")
    ap.add_argument("--quick", action="store_true", help=f"small sizes, for a smoke run: {QUICK}")
    ap.add_argument("--out", type=Path, default=OUT, help=f"results folder (default {OUT.relative_to(ROOT)})")
    ap.add_argument("--resume", action="store_true", help="continue a stopped or killed run from the steps it finished (OUT/steps)")
    a = ap.parse_args(argv)
    a.generators = tuple(g.strip() for g in a.generators.split(","))
    if a.quick:
        vars(a).update(QUICK)
    try:
        check_options(a)
    except ValueError as exc:
        ap.error(str(exc))
    jaxfdi.configure_cpu()
    jaxfdi.enable_compilation_cache()  # a resumed or repeated run reads its programs back
    identity = dict(options={k: v for k, v in vars(a).items() if k not in ("out", "resume", "quick")}, jax=jax.__version__, devices=len(jax.local_devices()))
    return run_steps(
        lambda steps: run(a, steps), a.out / "steps", identity, a.resume, sys.argv[1:] if argv is None else argv, "experiments/residual_comparison.py"
    )


def run(a, steps) -> None:
    """The whole study, each calibration, tuning run and comparison a step of ``steps``."""
    out = a.out
    t0 = time.perf_counter()
    results = dict(cpu=cpu_name(), scenarios=a.scenarios, steps=a.steps, tune_budget_s=a.tune_budget)
    defaults = {g: jaxfdi.default_params(generator=g) for g in a.generators}
    results["default_thresholds"] = {g: steps(f"thresholds_{g}", lambda g=g: default_thresholds(defaults[g], g, a)) for g in a.generators}
    tuned, results["tuning"] = {}, {}
    for g in a.generators:
        r = steps(f"tune_{g}", lambda g=g: tune_one(defaults[g], g, a))
        tuned[g] = jaxfdi.io.params_from_dict(dict(format=jaxfdi.io.PARAMS_FORMAT, params=r["params"]), f"step tune_{g}")
        jaxfdi.io.save_params(out / f"tuned_{g}.json", tuned[g])
        results["tuning"][g] = r["summary"]

    # 3a. the decoupled servos: defaults and tuned side by side
    servo_candidates = {**{f"{g}, default": p for g, p in defaults.items()}, **{f"{g}, tuned": p for g, p in tuned.items()}}
    servo = results["servo"] = steps("servo", lambda: compare(servo_candidates, servo_config(a), "the decoupled servos"))

    # 3b. the coupled arm: thresholds calibrated there (same false-alarm target)
    rate = a.rigid_false_alarm_rate
    rigid = {f"{g} (servo model)": p for g, p in defaults.items()}
    rigid |= {f"{g} (rigid model)": jaxfdi.default_params(generator=g, model="rigid") for g in a.generators if g in RIGID_MODEL}
    rigid |= {f"{g} tuned on the servos (servo model)": p for g, p in tuned.items()}
    for i, (label, p) in enumerate(rigid.items()):
        cal = steps(
            f"rigid_threshold_{i}",
            lambda p=p: tuning.calibrate_thresholds(p, false_alarm_rate=rate, n_runs=a.rigid_calibration_runs, n_steps=a.steps, seed=31, plant="rigid"),
        )
        rigid[label] = with_values(p, threshold=cal["threshold"])
    coupled = steps("rigid", lambda: compare(rigid, rigid_config(a), "the coupled arm"))
    results["rigid"] = coupled | dict(false_alarm_rate_target=rate)

    title = "Decoupled servos: delay against false alarms as each generator's thresholds sweep (circles: calibrated h)"
    save_figure(comparison_figure(servo, title), out / "servo.png")
    save_figure(comparison_figure(coupled, "Coupled arm, thresholds calibrated on it: delay against false alarms as the thresholds sweep"), out / "rigid.png")
    # the run's own seconds (a resumed run: this part's); each step keeps its own
    results["seconds"] = time.perf_counter() - t0
    text = [
        f"# Residual generators side by side ({cpu_name()})",
        "",
        f"## Decoupled servos: {a.scenarios} faulty + {a.scenarios} fault-free + {a.scenarios // 2} sensor-fault runs x {a.steps} steps",
        "",
        tuning.format_comparison(servo),
        "",
        f"## Coupled arm, thresholds calibrated on it for {rate:g} false alarms per run: {a.scenarios // 2} faulty + {a.scenarios // 2} fault-free runs",
        "",
        tuning.format_comparison(coupled),
    ]
    jaxfdi.io.save_text(out / "table.md", "\n".join(text) + "\n")
    jaxfdi.io.save_json(out / "results.json", results)
    print("\n".join(text))
    print(f"\nwritten {out} in {results['seconds']:.0f} s")


if __name__ == "__main__":
    sys.exit(main())
