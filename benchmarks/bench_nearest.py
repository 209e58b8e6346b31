"""Exact nearest_reachable (jit, float32, traced mixed fault matrices) vs bounded least-squares IK.

The exact method runs on every core: ``jaxfdi.configure_cpu()`` splits the CPU into one
device per core, the targets are sharded over them (``shard_map``) and each device walks its
share in chunks (``lax.map``).

The least-squares baseline is what ikpy does: ``scipy.optimize.least_squares`` on the tip
residual with the joint limits as bounds (trf), one target at a time from the middle of the
limits. It runs on a subsample; its distance is measured from FK of its answer and compared
with the exact distance of the same targets.

    python benchmarks/bench_nearest.py [--n 1000000] [--n-ls 1000] [--chunk 4096]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import jaxfdi

jaxfdi.configure_cpu()  # one device per core, before JAX starts

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.sharding import PartitionSpec  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

from jaxfdi import Arm, Lock, nearest_reachable  # noqa: E402
from jaxfdi.sim.devices import SCENARIO_AXIS, scenario_mesh, shard_scenarios  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1_000_000, help="targets for the exact method")
    ap.add_argument("--n-ls", type=int, default=1000, help="targets for least_squares (a subsample)")
    ap.add_argument("--chunk", type=int, default=4096, help="targets per vectorised chunk (lax.map)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "bench_nearest.json"))
    args = ap.parse_args()

    arm = Arm()
    lo, hi, lengths = np.asarray(arm.lower), np.asarray(arm.upper), np.asarray(arm.lengths)
    rng = np.random.default_rng(args.seed)
    mesh = scenario_mesh()
    n_dev = mesh.devices.size
    n = (args.n // (args.chunk * n_dev)) * args.chunk * n_dev
    masks = rng.integers(0, 2, (n, 3)).astype(bool)  # all 8 fault matrices, mixed
    theta0 = rng.uniform(lo, hi, (n, 3)).astype(np.float32)
    targets = rng.uniform([-1.5, -1.0], [2.6, 2.6], (n, 2)).astype(np.float32)

    def local(m, t0, p):
        def chunk(x):
            r = nearest_reachable(arm, Lock(x[0], x[1]), x[2])
            return r.distance, r.reachable, r.theta

        shape = lambda a, k: a.reshape(-1, args.chunk, k)  # noqa: E731
        d, reach, th = jax.lax.map(chunk, (shape(m, 3), shape(t0, 3), shape(p, 2)))
        return d.reshape(-1), reach.reshape(-1), th.reshape(-1, 3)

    spec = PartitionSpec(SCENARIO_AXIS)
    exact = jax.jit(jax.shard_map(local, mesh=mesh, in_specs=(spec, spec, spec), out_specs=spec, check_vma=False))
    dm, dt0, dp = shard_scenarios((jnp.asarray(masks), jnp.asarray(theta0), jnp.asarray(targets)), mesh)
    t = time.perf_counter()
    jax.block_until_ready(exact(dm, dt0, dp))
    compile_s = time.perf_counter() - t
    runs = []
    for _ in range(3):
        t = time.perf_counter()
        d_exact, reach, th_exact = jax.block_until_ready(exact(dm, dt0, dp))
        runs.append(time.perf_counter() - t)
    exact_s = min(runs)
    exact_rate = n / exact_s

    # baseline on a subsample, in float64 (its best case)
    idx = rng.choice(n, size=min(args.n_ls, n), replace=False)

    def fk(th):
        phi = np.cumsum(th)
        return np.array([np.sum(lengths * np.cos(phi)), np.sum(lengths * np.sin(phi))])

    ls_d = np.empty(len(idx))
    t = time.perf_counter()
    for k, i in enumerate(idx):
        free = ~masks[i]
        t0 = theta0[i].astype(float)
        p = targets[i].astype(float)
        if not free.any():
            ls_d[k] = np.linalg.norm(fk(t0) - p)
            continue

        def resid(x, free=free, t0=t0, p=p):
            th = t0.copy()
            th[free] = x
            return fk(th) - p

        x0 = 0.5 * (lo + hi)[free]
        sol = least_squares(resid, x0, bounds=(lo[free], hi[free]), method="trf")
        ls_d[k] = np.linalg.norm(resid(sol.x))
    ls_s = time.perf_counter() - t
    ls_rate = len(idx) / ls_s

    # the exact answers of the subsample, recomputed in float64 for the comparison
    jax.config.update("jax_enable_x64", True)
    ex64 = nearest_reachable(arm, Lock(masks[idx], theta0[idx].astype(np.float64)), targets[idx].astype(np.float64))
    d64 = np.asarray(ex64.distance)
    d32 = np.asarray(d_exact)[idx]
    worse = ls_d - d64
    out = {
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "jax": jax.__version__, "device": str(jax.devices()[0]), "n_devices": int(n_dev)},
        "n_exact": n,
        "chunk": args.chunk,
        "exact_compile_s": compile_s,
        "exact_s": exact_s,
        "exact_targets_per_s": exact_rate,
        "exact_reachable_fraction": float(np.mean(np.asarray(reach))),
        "n_least_squares": int(len(idx)),
        "least_squares_s": ls_s,
        "least_squares_targets_per_s": ls_rate,
        "throughput_ratio": exact_rate / ls_rate,
        "exact_never_larger": bool(np.all(d64 <= ls_d + 1e-12)),
        "max_exact_minus_ls_m": float(np.max(d64 - ls_d)),
        "ls_nonoptimal_fraction_1e-6": float(np.mean(worse > 1e-6)),
        "ls_nonoptimal_fraction_1e-3": float(np.mean(worse > 1e-3)),
        "ls_max_excess_m": float(np.max(worse)),
        "float32_vs_float64_max_abs_m": float(np.max(np.abs(d32 - d64))),
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2))
    rows = [
        ("method", "targets", "seconds", "targets/s"),
        (f"exact nearest_reachable (jit, f32, {n_dev} devices)", f"{n}", f"{exact_s:.3f}", f"{exact_rate:,.0f}"),
        ("scipy least_squares trf + bounds", f"{len(idx)}", f"{ls_s:.3f}", f"{ls_rate:,.0f}"),
    ]
    w = [max(len(r[i]) for r in rows) for i in range(4)]
    for r in rows:
        print("  ".join(c.ljust(w[i]) for i, c in enumerate(r)))
    print(f"throughput ratio: {out['throughput_ratio']:,.0f}x   (compile {compile_s:.1f} s, not counted)")
    print(f"exact never farther than least_squares: {out['exact_never_larger']} (max exact - ls = {out['max_exact_minus_ls_m']:.2e} m)")
    print(
        f"least_squares non-optimal: {100 * out['ls_nonoptimal_fraction_1e-6']:.1f}% by > 1e-6 m, "
        f"{100 * out['ls_nonoptimal_fraction_1e-3']:.1f}% by > 1e-3 m (worst {out['ls_max_excess_m']:.3f} m)"
    )
    print(f"float32 vs float64 exact distance: max |diff| = {out['float32_vs_float64_max_abs_m']:.2e} m")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
