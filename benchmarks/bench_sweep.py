"""Sweep overhead at scale: a chunked, resumable sweep against the bare simulator.

Runs the sweep ``sweeps/million.toml`` (1,000,000 scenarios x 3000 steps; ``--scenarios``
scales it down) with ``jaxfdi.sweep.run_sweep`` + ``merge``, and measures the pure
simulation time of the same chunks (same compiled shape, no generation, no I/O):
``simulate`` on one pre-built chunk, timed before and after the sweep. Reports

  * sweep wall time (chunks), merge time, total;
  * pure simulation time = n_chunks x (best per-chunk simulate time);
  * host overhead = (wall - time in simulate + merge of the data) / (wall + merge of the
    data), from timers inside the run (generation, columns, atomic chunk writes, merge);
    robust to other load on the machine;
  * overhead against the separately timed pure simulation (sensitive to other load);
  * scenarios/s and scenario-steps/s;
  * the soak figures: the process's resident memory after every chunk (flat memory: the
    growth from chunk 10 to the last), its peak, the output folder's disk use after the chunks
    and after the merge, and the SHA-256 of every merged result file (``results.npz``,
    ``cells.npz``, ``cells.csv``), so a re-run can be compared file by file.

Writes benchmarks/results/sweep.json.

    python benchmarks/bench_sweep.py [--scenarios 1000000] [--out /tmp/bench_sweep]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import resource
import shutil
import time
import tomllib
from pathlib import Path

from jaxfdi import configure_cpu

ROOT = Path(__file__).resolve().parents[1]


def pure_chunk_time(spec, repeats=3):
    import jax

    from jaxfdi import sweep as sw
    from jaxfdi.batching import pad_to
    from jaxfdi.sim.run import simulate

    scen, params, _ = sw.chunk_scenarios(spec, 0)
    scen = pad_to(scen, spec.chunk_size)
    jax.block_until_ready(simulate(scen, params=params, n_steps=spec.steps))  # compile (cached afterwards)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(simulate(scen, params=params, n_steps=spec.steps))
        times.append(time.perf_counter() - t0)
    return min(times), times


def rss_mb() -> float:
    """This process's resident memory now (MB; Linux ``/proc``)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS in /proc/self/status")


def disk_mb(folder: Path) -> float:
    return sum(f.stat().st_size for f in folder.rglob("*") if f.is_file()) / 2**20


class MemoryTrace:
    """A sweep progress callback recording the resident memory after every chunk."""

    def __init__(self):
        self.rss = []

    def __call__(self, done, total, info):
        self.rss.append(rss_mb())


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=1_000_000)
    ap.add_argument("--out", type=Path, default=Path("/tmp/bench_sweep"))
    ap.add_argument("--keep", action="store_true", help="keep the output folder")
    args = ap.parse_args()
    configure_cpu()
    import jax

    from jaxfdi import sweep as sw

    cfg = tomllib.loads((ROOT / "sweeps" / "million.toml").read_text())
    cfg["sweep"]["samples"] = max(1, args.scenarios // 8)
    spec = sw.load_sweep(cfg)
    if args.out.exists():
        shutil.rmtree(args.out)
    print(
        f"{spec.n_scenarios} scenarios x {spec.steps} steps, {spec.n_chunks} chunks of {spec.chunk_size}, {len(jax.devices())} {jax.default_backend()} devices"
    )
    before, tb = pure_chunk_time(spec)
    print(f"pure simulate per chunk (before): {before:.3f} s  {tb}")
    trace = MemoryTrace()
    t = sw.run_sweep(spec, args.out, progress=trace)
    disk_chunks = disk_mb(args.out)
    m = sw.merge(spec, args.out)
    disk_total = disk_mb(args.out)
    sha = {f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in sorted(args.out.iterdir()) if f.name in ("results.npz", "cells.npz", "cells.csv")}
    first = min(10, len(trace.rss)) - 1  # chunk 10 (or the first, for small runs)
    after, ta = pure_chunk_time(spec)
    print(f"pure simulate per chunk (after): {after:.3f} s  {ta}")
    per_chunk = min(before, after)
    pure = per_chunk * spec.n_chunks
    pure_mean = 0.5 * (before + after) * spec.n_chunks
    res = dict(
        scenarios=spec.n_scenarios,
        steps=spec.steps,
        chunks=spec.n_chunks,
        chunk_size=spec.chunk_size,
        devices=len(jax.devices()),
        backend=jax.default_backend(),
        sweep_wall_s=t["wall_s"],
        sim_s=t["sim_s"],
        gen_s=t["gen_s"],
        chunk_write_s=t["write_s"],
        merge_s=m["merge_s"],
        host_overhead=(t["wall_s"] - t["sim_s"] + m["merge_data_s"]) / (t["wall_s"] + m["merge_data_s"]),
        merge_data_s=m["merge_data_s"],
        total_s=t["wall_s"] + m["merge_s"],
        pure_sim_s=pure,
        pure_sim_mean_s=pure_mean,
        pure_chunk_s_before=before,
        pure_chunk_s_after=after,
        overhead_vs_best=(t["wall_s"] - pure) / t["wall_s"],
        overhead_vs_mean=(t["wall_s"] - pure_mean) / t["wall_s"],
        scenarios_per_s=spec.n_scenarios / t["wall_s"],
        scenario_steps_per_s=spec.n_scenarios * spec.steps / t["wall_s"],
        pure_scenario_steps_per_s=spec.chunk_size * spec.steps / per_chunk,
        rss_mb_per_chunk=[round(r, 1) for r in trace.rss],
        rss_growth_mb_chunk10_to_last=trace.rss[-1] - trace.rss[first],
        rss_max_over_chunks_mb=max(trace.rss),
        peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        disk_mb_chunks=disk_chunks,
        disk_mb_with_merge=disk_total,
        sha256=sha,
    )
    print(json.dumps(res, indent=2))
    out = ROOT / "benchmarks" / "results" / ("sweep.json" if args.scenarios == 1_000_000 else f"sweep_{spec.n_scenarios}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    if not args.keep:
        shutil.rmtree(args.out)


if __name__ == "__main__":
    main()
