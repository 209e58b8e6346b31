"""``jaxfdi tune``: gradient tuning of the FDI gains ``K_R``, ``K_I`` and thresholds ``h``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

# option name -> (type, default, help); a --config JSON file may set any of these keys
OPTIONS = {
    "iterations": (int, 400, "maximum optimiser steps (default 400; the budget caps the time)"),
    "budget": (float, 420.0, "wall-clock limit of the optimisation in s, compile included (default 420)"),
    "batch_size": (int, 512, "scenarios per fresh minibatch (default 512)"),
    "steps": (int, 3000, "horizon in samples of 1 ms (default 3000)"),
    "seed": (int, 0, "seed of the minibatches (default 0)"),
    "learning_rate": (float, 0.05, "Adam step in log space (default 0.05)"),
    "temperature_start": (float, 0.1, "sigmoid temperature T at the start, V (default 0.1)"),
    "temperature_end": (float, 0.01, "sigmoid temperature T at the end, V (default 0.01)"),
    "false_alarm_rate": (float, 2.5e-4, "target false alarms per noisy fault-free run, all joints together; sets the thresholds (default 2.5e-4)"),
    "calibration_runs": (int, 65536, "fault-free runs of the final empirical threshold calibration; 0: keep the Gumbel estimate (default 65536)"),
    "rho_max": (float, 0.999, "bound on the observer loop's spectral radius (default 0.999)"),
    "speed_ratio": (float, 1.0, "observer's slowest mode at least this times faster than the plant's PI loop (default 1)"),
    "block": (int, 64, "checkpoint block length in samples (default 64)"),
    "mismatch": (float, 0.05, "relative plant/model mismatch of the minibatches (default 0.05)"),
    "encoder_noise": (float, 2e-4, "encoder noise std in rad (default 2e-4)"),
    "recalibrate_every": (int, 40, "re-calibrate the thresholds' Gumbel estimate every this many iterations; 0: never (default 40)"),
    "recalibrate_runs": (int, 24000, "fault-free runs of each re-calibration (default 24000)"),
    "eval_scenarios": (int, 1024, "held-out scenarios (faulty and as many fault-free) for the final check; 0: skip (default 1024)"),
}


def register(sub) -> None:
    p = sub.add_parser(
        "tune",
        help="tune the FDI gains K_R, K_I, the adaptive-threshold gains a and the thresholds h by gradients through the simulator",
        description=(
            "Minimises a smooth surrogate of the expected isolation delay, at thresholds set by the gains for a "
            "target false-alarm rate (Gumbel tail of fault-free peaks), plus a stability/speed penalty on the "
            "observer loop, with Adam on fresh minibatches of scenarios (5 % mismatch, encoder noise); then "
            "calibrates the thresholds on many fault-free runs, checks the result with hard thresholds on a "
            "held-out batch and writes a params file for `jaxfdi demo --params` and jaxfdi.io.load_params."
        ),
    )
    for name, (typ, default, text) in OPTIONS.items():
        p.add_argument("--" + name.replace("_", "-"), dest=name, type=typ, default=None, help=text)
    p.add_argument("--start", type=Path, default=None, help="params file to start from (default: built-in defaults)")
    p.add_argument("--config", type=Path, default=None, help="JSON file with any of the options above (command-line values win)")
    p.add_argument("--out", type=Path, default=Path("jaxfdi_tuned.json"), help="params file to write (default ./jaxfdi_tuned.json)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def resolve_options(args: argparse.Namespace) -> dict:
    """Defaults, overridden by the ``--config`` file, overridden by the command line; checked."""
    opts = {k: v[1] for k, v in OPTIONS.items()}
    if args.config is not None:
        try:
            data = json.loads(Path(args.config).read_text())
        except FileNotFoundError as exc:
            raise ValueError(f"config file {args.config} does not exist") from exc
        except json.JSONDecodeError as exc:
            raise ValueError(f"config file {args.config} is not valid JSON: {exc}") from exc
        if not isinstance(data, dict):
            raise ValueError(f"config file {args.config} must hold a JSON object")
        unknown = sorted(set(data) - set(OPTIONS))
        if unknown:
            raise ValueError(f"config file {args.config}: unknown keys {unknown}; allowed: {sorted(OPTIONS)}")
        for k, v in data.items():
            typ = OPTIONS[k][0]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or (typ is int and not float(v).is_integer()):
                raise ValueError(f"config file {args.config}: '{k}' must be {'an integer' if typ is int else 'a number'}, got {v!r}")
            opts[k] = typ(v)
    for k in OPTIONS:
        if getattr(args, k, None) is not None:
            opts[k] = getattr(args, k)
    for k in ("iterations", "batch_size", "steps", "block"):
        if opts[k] < 1:
            raise ValueError(f"--{k.replace('_', '-')} must be >= 1, got {opts[k]}")
    for k in ("budget", "learning_rate", "temperature_start", "temperature_end"):
        if not opts[k] > 0:
            raise ValueError(f"--{k.replace('_', '-')} must be > 0, got {opts[k]}")
    if not 0 < opts["false_alarm_rate"] < 0.5:
        raise ValueError(f"--false-alarm-rate must be in (0, 0.5), got {opts['false_alarm_rate']}")
    for k in ("eval_scenarios", "calibration_runs", "recalibrate_every", "recalibrate_runs"):
        if opts[k] < 0:
            raise ValueError(f"--{k.replace('_', '-')} must be >= 0, got {opts[k]}")
    return opts


def run(args: argparse.Namespace) -> int:
    from .parallel import configure_cpu

    configure_cpu()
    opts = resolve_options(args)
    import jax
    import numpy as np

    from . import io, tuning
    from .simulate import default_params, simulate

    base = io.load_params(args.start) if args.start else default_params()
    print(f"jaxfdi tune: minibatches of {opts['batch_size']} scenarios x {opts['steps']} steps on {len(jax.devices())} {jax.default_backend()} device(s), "
          f"at most {opts['iterations']} iterations / {opts['budget']:g} s")
    result = tuning.tune(
        base,
        iterations=opts["iterations"],
        budget=opts["budget"],
        batch_size=opts["batch_size"],
        n_steps=opts["steps"],
        seed=opts["seed"],
        learning_rate=opts["learning_rate"],
        temperature=(opts["temperature_start"], opts["temperature_end"]),
        false_alarm_rate=opts["false_alarm_rate"],
        calibration_runs=opts["calibration_runs"],
        rho_max=opts["rho_max"],
        speed_ratio=opts["speed_ratio"],
        block=opts["block"],
        mismatch=opts["mismatch"],
        encoder_noise=opts["encoder_noise"],
        recalibrate_every=opts["recalibrate_every"],
        recalibrate_runs=opts["recalibrate_runs"],
        progress=not args.no_progress,
    )
    p = result.params
    fmt = lambda v: "(" + ", ".join(f"{x:.4g}" for x in np.asarray(v)) + ")"  # noqa: E731
    print(f"\n{len(result.history)} iterations in {result.seconds:.1f} s")
    print(f"K_R = {fmt(p.observer.k_r)} V/rad, K_I = {fmt(p.observer.k_i)} V/(rad s), a = {fmt(p.detector.effort_gain)}, h = {fmt(p.detector.threshold)} V")
    print(f"observer loop spectral radius {fmt(result.spectral_radius)} (bound {fmt(tuning.default_radius(p, opts['rho_max'], opts['speed_ratio']))})")
    cal = result.calibration
    if cal is not None:
        print(f"thresholds calibrated on {cal['n_runs']} fault-free runs for {cal['false_alarm_rate']:.3g} false alarms per run "
              f"({cal['false_alarm_rate_calibration']:.3g} on the calibration runs; Gumbel estimate of the last step {fmt(cal['gumbel_threshold'])} V) in {cal['seconds']:.1f} s")
    evaluation = None
    if opts["eval_scenarios"]:
        faulty, free = tuning.evaluation_batches(opts["eval_scenarios"], opts["eval_scenarios"], seed=opts["seed"] + 987654, mismatch=opts["mismatch"], encoder_noise=opts["encoder_noise"])
        evaluation = {}
        for name, params in (("start", base), ("tuned", p)):
            m_f = jax.device_get(simulate(faulty, params=params, n_steps=opts["steps"]))
            m_0 = jax.device_get(simulate(free, params=params, n_steps=opts["steps"]))
            evaluation[name] = tuning.hard_statistics(m_f, m_0)
        print(f"\nheld-out check, hard thresholds ({opts['eval_scenarios']} faulty + {opts['eval_scenarios']} fault-free runs):")
        for name, s in evaluation.items():
            print(f"  {name:5s}: isolation delay mean {s['isolation_delay_mean_ms']:.1f} ms, p95 {s['isolation_delay_p95_ms']:.1f} ms; "
                  f"false alarms {s['false_alarms_fault_free']}/{s['n_fault_free']} fault-free; missed {s['missed']}; isolated {s['isolation_accuracy']:.1%}")
    io.save_params(args.out, p, history=result.history, options=opts, spectral_radius=result.spectral_radius, seconds=result.seconds, evaluation=evaluation, calibration=cal)
    print(f"params written to {args.out} (use: jaxfdi demo --params {args.out})")
    return 0
