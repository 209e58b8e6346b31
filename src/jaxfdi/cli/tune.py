"""``jaxfdi tune``: gradient tuning of the FDI gains ``K_R``, ``K_I`` and thresholds ``h``."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import jax
import numpy as np

from jaxfdi import io, tuning
from jaxfdi.cli.progress import Bar
from jaxfdi.cli.stopping import GracefulStop, resume_command
from jaxfdi.io import read_json
from jaxfdi.plants import PLANTS
from jaxfdi.residuals import generator_names
from jaxfdi.sim.devices import backends_started, configure_cpu
from jaxfdi.sim.params import default_params
from jaxfdi.sim.run import simulate
from jaxfdi.tuning.train import TuneConfig

# option name (--flag, --config key) -> (TuneConfig field, help); types and defaults come
# from TuneConfig, except where the command's defaults differ (CLI_DEFAULTS)
OPTIONS = {
    "iterations": ("iterations", "maximum optimiser steps (default 400; the budget caps the time)"),
    "budget": ("budget", "wall-clock limit of the optimisation in s, compile included (default 420)"),
    "batch_size": ("batch_size", "scenarios per fresh minibatch (default 512)"),
    "steps": ("n_steps", "horizon in samples of 1 ms (default 3000)"),
    "seed": ("seed", "seed of the minibatches and calibrations (default 0)"),
    "learning_rate": ("learning_rate", "Adam step in log space (default 0.05)"),
    "temperature_start": ("temperature_start", "sigmoid temperature T at the start, V (default 0.1)"),
    "temperature_end": ("temperature_end", "sigmoid temperature T at the end, V (default 0.01)"),
    "false_alarm_rate": ("false_alarm_rate", "target false alarms per noisy fault-free run, all joints together; sets the thresholds (default 2.5e-4)"),
    "calibration_runs": ("calibration_runs", "fault-free runs of the final empirical threshold calibration; 0: keep the Gumbel estimate (default 65536)"),
    "rho_max": ("rho_max", "bound on the observer loop's spectral radius (default 0.999)"),
    "speed_ratio": ("speed_ratio", "observer's slowest mode at least this times faster than the plant's PI loop (default 1)"),
    "block": ("block", "checkpoint block length in samples (default 64)"),
    "mismatch": ("mismatch", "relative plant/model mismatch of the minibatches (default 0.05)"),
    "encoder_noise": ("encoder_noise", "encoder noise std in rad (default 2e-4)"),
    "recalibrate_every": ("recalibrate_every", "re-calibrate the thresholds' Gumbel estimate every this many iterations; 0: never (default 40)"),
    "recalibrate_runs": ("recalibrate_runs", "fault-free runs of each re-calibration (default 24000)"),
}
CLI_DEFAULTS = dict(iterations=400, budget=420.0)
EVAL_HELP = "held-out scenarios (faulty and as many fault-free) for the final check; 0: skip (default 1024)"


def option_type(field: str):
    return float if field == "budget" else type(getattr(TuneConfig(), field))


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
    for name, (field, text) in OPTIONS.items():
        p.add_argument("--" + name.replace("_", "-"), dest=name, type=option_type(field), default=None, help=text)
    p.add_argument("--plant", choices=PLANTS, default=None, help="real joints of the runs: decoupled DC servos or the coupled rigid-body arm (default servo)")
    p.add_argument("--eval-scenarios", dest="eval_scenarios", type=int, default=None, help=EVAL_HELP)
    p.add_argument("--start", type=Path, default=None, help="params file to start from (default: built-in defaults)")
    p.add_argument(
        "--generator",
        default=None,
        choices=generator_names(),
        help="residual generator to tune, from its defaults (default: the paper's observer; with --start: the file's)",
    )
    p.add_argument("--config", type=Path, default=None, help="JSON file with any of the options above (command-line values win)")
    p.add_argument("--out", type=Path, default=Path("jaxfdi_tuned.json"), help="params file to write (default ./jaxfdi_tuned.json)")
    p.add_argument(
        "--checkpoint",
        type=Path,
        default=None,
        help="file of the run's state, written atomically (default: --out with .checkpoint.npz; removed once --out is written)",
    )
    p.add_argument("--checkpoint-every", dest="checkpoint_every", type=int, default=10, help="iterations between checkpoints (default 10)")
    p.add_argument("--resume", action="store_true", help="continue the run saved in --checkpoint (killed or stopped); refused for another configuration")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def resolve_options(args: argparse.Namespace) -> tuple[TuneConfig, int]:
    """Defaults, overridden by the ``--config`` file, overridden by the command line; checked
    by ``TuneConfig``. Returns ``(config, held-out scenarios)``."""
    opts = {}
    if args.config is not None:
        data = read_json(args.config, "config file")
        if not isinstance(data, dict):
            raise ValueError(f"config file {args.config} must hold a JSON object")
        unknown = sorted(set(data) - set(OPTIONS) - {"eval_scenarios", "plant"})
        if unknown:
            raise ValueError(f"config file {args.config}: unknown keys {unknown}; allowed: {sorted([*OPTIONS, 'eval_scenarios', 'plant'])}")
        for k, v in data.items():
            if k == "plant":  # checked by TuneConfig
                opts[k] = v
                continue
            typ = int if k == "eval_scenarios" else option_type(OPTIONS[k][0])
            if isinstance(v, bool) or not isinstance(v, (int, float)) or (typ is int and not float(v).is_integer()):
                raise ValueError(f"config file {args.config}: '{k}' must be {'an integer' if typ is int else 'a number'}, got {v!r}")
            opts[k] = typ(v)
    for k in (*OPTIONS, "eval_scenarios", "plant"):
        if getattr(args, k, None) is not None:
            opts[k] = getattr(args, k)
    n_eval = opts.pop("eval_scenarios", 1024)
    if n_eval < 0:
        raise ValueError(f"--eval-scenarios must be >= 0, got {n_eval}")
    fields = CLI_DEFAULTS | {OPTIONS[k][0] if k in OPTIONS else k: v for k, v in opts.items()}
    try:
        return TuneConfig(**fields), n_eval
    except ValueError as exc:  # name the flag the user typed
        flags = {field: "--" + name.replace("_", "-") for name, (field, _) in OPTIONS.items()}
        msg = str(exc)
        field = next((f for f in sorted(flags, key=len, reverse=True) if msg.startswith(f)), None)
        raise ValueError(flags[field] + msg[len(field) :] if field else msg) from exc


def checkpoint_of(args: argparse.Namespace) -> Path:
    """The checkpoint file, checked before any work: writable, and an earlier run's file kept
    unless ``--resume`` continues it."""
    path = Path(args.checkpoint) if args.checkpoint is not None else Path(args.out).with_suffix(".checkpoint.npz")
    io.writable_folder(path.resolve().parent, "the folder of --checkpoint")
    if args.checkpoint_every < 1:
        raise ValueError(f"--checkpoint-every must be >= 1, got {args.checkpoint_every}")
    if path.exists() and not args.resume:
        raise ValueError(f"{path} holds the checkpoint of an earlier run: continue it with --resume, or remove it to start over")
    if args.resume and not path.exists():
        print(f"no checkpoint {path} yet: starting from the first iteration")
    return path


def run(args: argparse.Namespace) -> int:

    if not backends_started():  # in-process callers (tests, notebooks) keep their layout
        configure_cpu()
    config, n_eval = resolve_options(args)
    io.writable_folder(Path(args.out).resolve().parent, "the folder of --out")
    checkpoint = checkpoint_of(args)
    base = io.load_params(args.start) if args.start else default_params(generator=args.generator) if args.generator else default_params()
    if args.start and args.generator and base.generator.name != args.generator:
        raise ValueError(f"--generator {args.generator} but the --start file holds the {base.generator.name!r} generator")
    print(
        f"jaxfdi tune: minibatches of {config.batch_size} scenarios x {config.n_steps} steps ({config.plant} plant) on {len(jax.devices())} {jax.default_backend()} device(s), "
        f"at most {config.iterations} iterations / {config.budget:g} s; checkpoint {checkpoint} every {args.checkpoint_every} iterations"
    )
    with GracefulStop("iteration") as stop:
        try:
            with Bar("tune", enabled=not args.no_progress) as bar, Bar("calibrate", "chunk", enabled=not args.no_progress) as cal_bar:
                kw = dict(checkpoint=checkpoint, checkpoint_every=args.checkpoint_every, resume=args.resume, stop=stop)
                result = tuning.tune(base, config, progress=bar, calibration_progress=cal_bar, **kw)
            evaluation = held_out_check(result, base, config, n_eval, stop)
        except tuning.TuneStopped as exc:
            print(f"\nstopped by {stop.name} after {exc.iterations_done} of {config.iterations} iterations; the state is in {checkpoint}")
            print(f"continue with: {resume_command(getattr(args, 'argv', []))}")
            return stop.exit_status
        except OSError as exc:
            if exc.errno not in io.DISK_FULL:
                raise
            raise ValueError(
                f"{exc.strerror} ({exc.filename}); the last checkpoint {checkpoint} is kept: free space, then {resume_command(getattr(args, 'argv', []))}"
            ) from exc
    io.save_params(
        args.out,
        result.params,
        history=result.history,
        options=dict(dataclasses.asdict(config), eval_scenarios=n_eval),
        spectral_radius=result.spectral_radius,
        seconds=result.seconds,
        evaluation=evaluation,
        calibration=result.calibration,
    )
    checkpoint.unlink(missing_ok=True)  # the params file holds the result now
    print(f"params written to {args.out} (use: jaxfdi demo --params {args.out})")
    return 0


def held_out_check(result, base, config: TuneConfig, n_eval: int, stop) -> dict | None:
    """Prints the tuned numbers and the hard-threshold check on ``n_eval`` held-out runs of
    the start and the tuned parameters; returns the check (None when ``n_eval`` is 0).
    A stop asked for by then raises ``TuneStopped`` (the finished loop is in the checkpoint)."""
    p = result.params
    fmt = lambda v: "(" + ", ".join(f"{x:.4g}" for x in np.asarray(v)) + ")"  # noqa: E731
    print(f"\n{len(result.history)} iterations in {result.seconds:.1f} s")
    if p.generator.observer_loop:
        print(f"K_R = {fmt(p.observer.k_r)} V/rad, K_I = {fmt(p.observer.k_i)} V/(rad s), a = {fmt(p.detector.effort_gain)}, h = {fmt(p.detector.threshold)} V")
        print(f"observer loop spectral radius {fmt(result.spectral_radius)} (bound {fmt(tuning.default_radius(p, config.rho_max, config.speed_ratio))})")
    else:
        values = ", ".join(f"{k} = {fmt(np.atleast_1d(v))}" for k, v in tuning.current_values(p).items())
        print(f"{p.generator.name}: {values}, h = {fmt(p.detector.threshold)}")
    cal = result.calibration
    if cal is not None:
        print(
            f"thresholds calibrated on {cal['n_runs']} fault-free runs for {cal['false_alarm_rate']:.3g} false alarms per run "
            f"({cal['false_alarm_rate_calibration']:.3g} on the calibration runs; Gumbel estimate of the last step {fmt(cal['gumbel_threshold'])} V) in {cal['seconds']:.1f} s"
        )
    if not n_eval:
        return None
    faulty, free = tuning.evaluation_batches(n_eval, n_eval, seed=config.seed, mismatch=config.mismatch, encoder_noise=config.encoder_noise, plant=config.plant)
    evaluation = {}
    for name, params in (("start", base), ("tuned", p)):
        if stop():
            raise tuning.TuneStopped(len(result.history), None)
        m_f = jax.device_get(simulate(faulty, params=params, n_steps=config.n_steps))
        m_0 = jax.device_get(simulate(free, params=params, n_steps=config.n_steps))
        evaluation[name] = tuning.hard_statistics(m_f, m_0)
    print(f"\nheld-out check, hard thresholds ({n_eval} faulty + {n_eval} fault-free runs):")
    for name, s in evaluation.items():
        print(
            f"  {name:5s}: isolation delay mean {s['isolation_delay_mean_ms']:.1f} ms, p95 {s['isolation_delay_p95_ms']:.1f} ms; "
            f"false alarms {s['false_alarms_fault_free']}/{s['n_fault_free']} fault-free; missed {s['missed']}; isolated {s['isolation_accuracy']:.1%}"
        )
    return evaluation
