"""``jaxfdi sweep FILE --out DIR``: a TOML sweep in fixed-size chunks, resumable, over many
devices and processes, with per-scenario results, per-cell summaries and plots.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import time
from pathlib import Path

import jax

from jaxfdi import io
from jaxfdi import sweep as sw
from jaxfdi.cli.progress import Bar
from jaxfdi.cli.stopping import GracefulStop, resume_command
from jaxfdi.sim.devices import backends_started, configure_cpu, init_distributed
from jaxfdi.sweep.store import Heartbeat, ProcessesSilent
from jaxfdi.viz.sweep import sweep_figures


def register(sub) -> None:
    p = sub.add_parser(
        "sweep",
        help="run a parameter sweep from a TOML file (chunked, resumable, multi-device, plots)",
        description=(
            "Expands the grid/random factors of a TOML sweep into scenarios, runs them in fixed-size chunks "
            "(each written atomically to DIR/chunks/), then merges them into results.npz/.csv (one row per "
            "scenario), cells.npz/.csv (one row per grid cell) and the [[plot]] figures. A killed sweep "
            "continues with --resume. On several hosts run the same command once per host with "
            "--coordinator/--num-processes/--process-id (or --distributed under SLURM/MPI): chunk i goes to "
            "process i % N; process 0 merges. See docs/sweeps.md."
        ),
    )
    p.add_argument("file", type=Path, help="the sweep's TOML file (e.g. sweeps/delay_vs_onset.toml)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default ./sweep_results/NAME)")
    p.add_argument("--resume", action="store_true", help="continue a sweep in --out: finished chunks are skipped")
    p.add_argument("--dry-run", action="store_true", help="print the expansion (grid, cells, chunks) and stop")
    p.add_argument("--merge-only", action="store_true", help="only merge the chunk files already in --out (after a multi-host run)")
    p.add_argument("--no-merge", action="store_true", help="run this process's chunks, do not merge")
    p.add_argument("--no-plots", action="store_true", help="skip the plots")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--cpu-devices", type=int, default=None, help="host CPU devices (default: one per core; CPU only)")
    p.add_argument("--coordinator", default=None, help="host:port of process 0 for jax.distributed (several hosts)")
    p.add_argument("--num-processes", type=int, default=None, help="number of processes sharing the sweep (default 1)")
    p.add_argument("--process-id", type=int, default=None, help="this process's index in [0, N) (default 0)")
    p.add_argument("--distributed", action="store_true", help="jax.distributed.initialize() from the environment (SLURM, Open MPI, JAX_* variables)")
    p.add_argument("--merge-timeout", type=float, default=86400.0, help="seconds process 0 waits for the other processes' chunks (default 1 day)")
    p.add_argument(
        "--host-timeout",
        type=float,
        default=120.0,
        help="with --coordinator/--distributed: seconds without a sign of life from a process whose chunks are missing after which process 0 stops waiting: it died (default 120)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:

    if args.cpu_devices is not None and args.cpu_devices < 1:
        raise ValueError(f"--cpu-devices must be >= 1, got {args.cpu_devices}")

    spec = sw.load_sweep(args.file)  # every config error before JAX starts
    out = args.out if args.out is not None else Path("sweep_results") / spec.name
    if args.dry_run:
        print(sw.describe(spec))
        return 0
    io.writable_folder(out, "the sweep output folder")  # a read-only folder: refused before JAX starts
    if spec.kind != "simulate":
        jax.config.update("jax_enable_x64", True)  # exact kinematics in float64
        t0 = time.perf_counter()
        runner = sw.run_zone_area if spec.kind == "zone_area" else sw.run_reach_map
        res = runner(spec, Path(out), plot=None if args.no_plots else sweep_figures)
        print(f"{spec.name}: {spec.kind} in {time.perf_counter() - t0:.1f} s; wrote {', '.join(res['files'])} in {out}/")
        return 0

    if not backends_started():  # in-process callers (tests, notebooks) keep their layout
        configure_cpu(args.cpu_devices)
    if args.host_timeout <= 0:
        raise ValueError(f"--host-timeout must be > 0 s, got {args.host_timeout:g}")
    pid, nproc = init_distributed(args.coordinator, args.num_processes, args.process_id, auto=args.distributed)
    if args.coordinator is not None or args.distributed:
        # the processes share the work by chunk index and files only: once each knows its
        # place, they leave the cluster, so that one that dies (its heartbeats stop) cannot
        # abort the others; a dead one is noticed by its silent heartbeat file (--host-timeout)
        jax.distributed.shutdown()

    beat = max(0.1, min(args.host_timeout / 6, 20.0))  # several beats per timeout, a disk touch at most every 0.1 s
    alive = Heartbeat(out, pid, beat) if nproc > 1 and not args.merge_only else contextlib.nullcontext()
    with GracefulStop("chunk") as stop, alive:
        if not args.merge_only:
            t = run_share(args, spec, out, pid, nproc, stop)
            if t["stopped"] or stop():
                done = spec.n_chunks - len(sw.missing_chunks(spec, out))
                print(
                    f"stopped by {stop.name}: {done} of {spec.n_chunks} chunks are finished in {out}/; continue with: {resume_command(getattr(args, 'argv', []))}"
                )
                return stop.exit_status
        if args.no_merge or pid != 0:
            if pid != 0:
                print(f"process {pid}: chunks done; process 0 merges")
            return 0
        if nproc > 1 and not args.merge_only:
            missing = len(sw.missing_chunks(spec, out))
            if missing:
                print(
                    f"process 0: waiting up to {args.merge_timeout:g} s for the other {nproc - 1} process(es): {missing} of {spec.n_chunks} chunks to go",
                    flush=True,
                )
            with Bar("other processes' chunks", "chunk", enabled=not args.no_progress) as bar:
                if not wait_for_others(args, spec, out, nproc, bar, stop):
                    print(f"stopped by {stop.name} while waiting for the other processes; merge later with: jaxfdi sweep {args.file} --out {out} --merge-only")
                    return stop.exit_status
        elif args.merge_only:
            sw.wait_for_chunks(spec, out, 0.0)
    t0 = time.perf_counter()
    m = sw.merge(spec, out, plot=None if args.no_plots else sweep_figures)
    print(f"merged {m['n_scenarios']} scenarios in {time.perf_counter() - t0:.1f} s: {', '.join(m['files'])} in {out}/")
    return 0


def wait_for_others(args: argparse.Namespace, spec, out: Path, nproc: int, bar, stop) -> bool:
    """Process 0 waits for the other processes' chunks (``wait_for_chunks``); in a cluster
    (every process started together), one silent for ``--host-timeout`` s is reported with the
    commands that finish the sweep."""
    coordinated = args.coordinator is not None or args.distributed
    try:
        return sw.wait_for_chunks(
            spec, out, args.merge_timeout, progress=bar, stop=stop, host_timeout=args.host_timeout if coordinated else None, num_processes=nproc
        )
    except ProcessesSilent as exc:
        again = " ".join(f"--process-id {p}" for p in exc.owners)
        raise ValueError(
            f"{exc}. Run it again with --resume ({again}, or the whole sweep on one host: jaxfdi sweep {args.file} --out {out} --resume); "
            f"then merge: jaxfdi sweep {args.file} --out {out} --merge-only"
        ) from exc


def run_share(args: argparse.Namespace, spec, out: Path, pid: int, nproc: int, stop) -> dict:
    """Runs this process's chunks (``run_sweep``), prints what it did and writes its timing;
    a full disk becomes an error that names the folder and says how to resume."""
    pause = float(os.environ.get("JAXFDI_SWEEP_PAUSE", "0") or 0)  # tests of kill-and-resume only
    n_local = len(jax.local_devices())
    print(
        f"jaxfdi sweep '{spec.name}': {spec.n_scenarios} scenarios x {spec.steps} steps in {spec.n_chunks} chunks of "
        f"{spec.chunk_size}; process {pid} of {nproc} on {n_local} {jax.default_backend()} device(s)",
        flush=True,
    )
    try:
        with Bar(spec.name, "scen", enabled=not args.no_progress) as bar:
            t = sw.run_sweep(spec, out, resume=args.resume, process_id=pid, num_processes=nproc, progress=bar, pause=pause, stop=stop)
    except OSError as exc:
        if exc.errno not in io.DISK_FULL:
            raise
        done = spec.n_chunks - len(sw.missing_chunks(spec, out))
        raise ValueError(
            f"{exc.strerror} ({exc.filename}); the {done} finished chunks in {out}/chunks are kept: free space, then {resume_command(getattr(args, 'argv', []))}"
        ) from exc
    rate = t["scenarios_run"] / t["wall_s"] if t["wall_s"] > 0 else float("nan")
    print(
        f"ran {t['chunks_run']} chunks ({t['scenarios_run']} scenarios) in {t['wall_s']:.1f} s ({rate:.4g} scen/s, "
        f"{rate * spec.steps:.3g} scen-steps/s); skipped {t['chunks_skipped']} finished chunks; "
        f"chunk writes {t['write_s']:.2f} s",
        flush=True,
    )
    for c, why in t["chunks_recomputed"].items():
        print(f"recomputed chunk {c} (the file on disk: {why})", flush=True)
    io.save_json(Path(out) / "timing" / f"process_{pid}.json", dict(t, n_devices=n_local, backend=jax.default_backend()))
    return t
