"""Exact nearest_reachable and is_reachable (jit, float32, traced mixed fault matrices) vs bounded least-squares IK.

The exact methods run on every core: ``jaxfdi.configure_cpu()`` splits the CPU into one
device per core, the targets are sharded over them (``shard_map``) and each device walks its
share in chunks (``lax.map``). The per-core figure comes from the same run in a subprocess
pinned to one core (one device). Targets are drawn with all 8 fault matrices mixed (the
headline) and, as the slowest case, with every joint free.

The "plain call" rows are what a user's script gets without asking: a fresh process with no
``configure_cpu`` and no ``XLA_FLAGS`` calls ``nearest_reachable`` / ``is_reachable`` on numpy
inputs (the call applies ``use_all_cores`` and splits the targets over the devices itself;
host-to-device copies counted), and the same with ``JAXFDI_CPU=keep`` (XLA's one device).

The least-squares baseline is what ikpy does: ``scipy.optimize.least_squares`` on the tip
residual with the joint limits as bounds (trf), one target at a time from the middle of the
limits. It runs on a subsample in the same process; its distance is measured from FK of its
answer and compared with the exact distance of the same targets (recomputed in float64).

Timings are the best of ``--repeats`` runs (the machine may be shared); the JSON keeps every
run. Writes benchmarks/results/nearest.json (nearest_quick.json with --quick).

    python benchmarks/bench_nearest.py [--n 1000000] [--n-ls 1000] [--chunk 4096] [--repeats 5] [--no-plain] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import jaxfdi

RESULTS = Path(__file__).parent / "results"


def draw(n: int, seed: int, faults: str, arm):
    """``n`` targets with their locks: every fault matrix mixed, or every joint free."""
    import numpy as np

    lo, hi = np.asarray(arm.lower), np.asarray(arm.upper)
    rng = np.random.default_rng(seed)
    masks = rng.integers(0, 2, (n, 3)).astype(bool)  # all 8 fault matrices, mixed
    if faults == "free":
        masks[:] = False
    theta0 = rng.uniform(lo, hi, (n, 3)).astype(np.float32)
    targets = rng.uniform([-1.5, -1.0], [2.6, 2.6], (n, 2)).astype(np.float32)
    return masks, theta0, targets


def exact_rates(n: int, chunk: int, seed: int, repeats: int, faults: str) -> dict:
    """targets/s of nearest_reachable and is_reachable on every device of this process."""
    import jax
    import jax.numpy as jnp
    from jax.sharding import PartitionSpec

    from jaxfdi import Arm, Lock, is_reachable, nearest_reachable
    from jaxfdi.sim.devices import SCENARIO_AXIS, scenario_mesh, shard_scenarios

    arm = Arm()
    mesh = scenario_mesh()
    n_dev = mesh.devices.size
    n = max(1, n // (chunk * n_dev)) * chunk * n_dev
    masks, theta0, targets = draw(n, seed, faults, arm)
    spec = PartitionSpec(SCENARIO_AXIS)

    def sharded(fn):
        def local(m, t0, p):
            shape = lambda a, k: a.reshape(-1, chunk, k)  # noqa: E731
            out = jax.lax.map(fn, (shape(m, 3), shape(t0, 3), shape(p, 2)))
            return jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), out)

        return jax.jit(jax.shard_map(local, mesh=mesh, in_specs=(spec, spec, spec), out_specs=spec, check_vma=False))

    def nearest(x):
        r = nearest_reachable(arm, Lock(x[0], x[1]), x[2])
        return r.distance, r.reachable, r.theta

    def reachable(x):
        return is_reachable(arm, Lock(x[0], x[1]), x[2])

    data = shard_scenarios((jnp.asarray(masks), jnp.asarray(theta0), jnp.asarray(targets)), mesh)
    out = {"n": n, "devices": int(n_dev), "faults": faults}
    results = {}
    for name, fn in (("nearest_reachable", sharded(nearest)), ("is_reachable", sharded(reachable))):
        t = time.perf_counter()
        results[name] = jax.block_until_ready(fn(*data))
        compile_s = time.perf_counter() - t
        runs = []
        for _ in range(repeats):
            t = time.perf_counter()
            jax.block_until_ready(fn(*data))
            runs.append(time.perf_counter() - t)
        out[name] = {"first_call_s": compile_s, "runs_s": runs, "best_s": min(runs), "targets_per_s": n / min(runs)}
    d, reach, _ = results["nearest_reachable"]
    out["reachable_fraction"] = float(jnp.mean(reach))
    out["is_reachable_disagreements"] = int(jnp.sum(results["is_reachable"] != reach))  # 0 expected
    return out, (masks, theta0, targets, jax.device_get(d))


def one_core(args) -> dict:
    """The mixed-fault figures in a subprocess pinned to one core (one device)."""
    code = (
        "import json, os, sys\n"
        f"os.sched_setaffinity(0, {{{min(os.sched_getaffinity(0))}}})\n"
        f"sys.path.insert(0, {str(Path(__file__).parent)!r})\n"
        "import jaxfdi\n"
        "jaxfdi.configure_cpu()\n"
        "import bench_nearest as b\n"
        f"print(json.dumps(b.exact_rates({args.n}, {args.chunk}, {args.seed}, {args.repeats}, 'mixed')[0]))\n"
    )
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)  # configure_cpu sets them, as in the parent
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def plain_rates(n: int, seed: int, repeats: int) -> dict:
    """targets/s of plain ``nearest_reachable`` / ``is_reachable`` calls on numpy inputs (mixed faults)."""
    import jax  # importing starts nothing: the first call still chooses the devices

    from jaxfdi import Arm, Lock, is_reachable, nearest_reachable

    arm = Arm()
    masks, theta0, targets = draw(n, seed, "mixed", arm)
    calls = {
        "nearest_reachable": lambda: nearest_reachable(arm, Lock(masks, theta0), targets),
        "is_reachable": lambda: is_reachable(arm, Lock(masks, theta0), targets),
    }
    out = {"n": n, "faults": "mixed"}
    for name, call in calls.items():
        t = time.perf_counter()
        first = jax.block_until_ready(call())
        compile_s = time.perf_counter() - t
        runs = []
        for _ in range(repeats):
            t = time.perf_counter()
            jax.block_until_ready(call())
            runs.append(time.perf_counter() - t)
        out[name] = {"first_call_s": compile_s, "runs_s": runs, "best_s": min(runs), "targets_per_s": n / min(runs)}
        if name == "nearest_reachable":
            out["reachable_fraction"] = float(first.reachable.mean())
            out["result_devices"] = len(first.distance.sharding.device_set)
    out["devices"] = len(jax.local_devices())
    return out


def plain_call(args, n: int, extra: dict) -> dict:
    """:func:`plain_rates` in a fresh process: no ``configure_cpu``, no ``XLA_FLAGS``, ``extra`` in its environment."""
    code = f"import json, sys\nsys.path.insert(0, {str(Path(__file__).parent)!r})\nimport bench_nearest as b\nprint(json.dumps(b.plain_rates({n}, {args.seed}, {args.repeats})))\n"
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAXFDI_CPU", "JAXFDI_KEEP_XLA_FLAGS")} | extra
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def least_squares_baseline(arm, masks, theta0, targets, idx):
    """Bounded trf least squares per target (float64); returns (seconds, distances)."""
    import numpy as np
    from scipy.optimize import least_squares

    lo, hi, lengths = np.asarray(arm.lower), np.asarray(arm.upper), np.asarray(arm.lengths)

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
    return time.perf_counter() - t, ls_d


def parse_args():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1_000_000, help="targets for the exact methods")
    ap.add_argument("--n-ls", type=int, default=1000, help="targets for least_squares (a subsample)")
    ap.add_argument("--chunk", type=int, default=4096, help="targets per vectorised chunk (lax.map)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=5, help="timed runs of each exact method (the best counts)")
    ap.add_argument("--no-one-core", action="store_true", help="skip the per-core subprocess")
    ap.add_argument("--no-plain", action="store_true", help="skip the plain-call subprocesses")
    ap.add_argument("--quick", action="store_true", help="small sizes, for a smoke run")
    ap.add_argument("--out", default=None, help="JSON path (default benchmarks/results/nearest.json)")
    args = ap.parse_args()
    if args.quick:
        args.n, args.n_ls, args.repeats = min(args.n, 131_072), min(args.n_ls, 100), min(args.repeats, 3)
    return args


def rates(r, name):
    return r[name]["targets_per_s"]


def record(args, machine, mixed, free, single, plain, plain_keep, ls_s, ls_d, d64, d32) -> dict:
    """The JSON record: every run, the headline rates under their historical keys, the comparison."""
    import numpy as np

    n_dev, n, worse = mixed["devices"], mixed["n"], ls_d - d64
    ls_rate = len(ls_d) / ls_s
    plain_rate = lambda r, name: None if r is None else rates(r, name)  # noqa: E731
    return {
        "machine": machine,
        "n_exact": n,
        "chunk": args.chunk,
        "repeats": args.repeats,
        "dtype": "float32",
        # the keys of earlier versions (benchmarks/bench_before_after.py reads the first two)
        "exact_targets_per_s": rates(mixed, "nearest_reachable"),
        "exact_compile_s": mixed["nearest_reachable"]["first_call_s"],
        "exact_s": mixed["nearest_reachable"]["best_s"],
        "exact_reachable_fraction": mixed["reachable_fraction"],
        "mixed_faults": mixed,
        "fault_free": free,
        "one_core": single,
        "plain_call": plain,
        "plain_call_keep": plain_keep,
        "nearest_targets_per_s_plain_call": plain_rate(plain, "nearest_reachable"),
        "nearest_first_call_s_plain_call": None if plain is None else plain["nearest_reachable"]["first_call_s"],
        "nearest_targets_per_s_plain_call_keep": plain_rate(plain_keep, "nearest_reachable"),
        "nearest_targets_per_s_all_cores": rates(mixed, "nearest_reachable"),
        "nearest_targets_per_s_per_core": rates(mixed, "nearest_reachable") / n_dev,
        "nearest_targets_per_s_one_core_run": plain_rate(single, "nearest_reachable"),
        "reachable_targets_per_s_all_cores": rates(mixed, "is_reachable"),
        "reachable_targets_per_s_per_core": rates(mixed, "is_reachable") / n_dev,
        "reachable_targets_per_s_one_core_run": plain_rate(single, "is_reachable"),
        "n_least_squares": int(len(ls_d)),
        "least_squares_s": ls_s,
        "least_squares_targets_per_s": ls_rate,
        "throughput_ratio": rates(mixed, "nearest_reachable") / ls_rate,
        "throughput_ratio_per_core": rates(mixed, "nearest_reachable") / n_dev / ls_rate,
        "exact_never_larger": bool(np.all(d64 <= ls_d + 1e-12)),
        "max_exact_minus_ls_m": float(np.max(d64 - ls_d)),
        "ls_nonoptimal_fraction_1e-6": float(np.mean(worse > 1e-6)),
        "ls_nonoptimal_fraction_1e-3": float(np.mean(worse > 1e-3)),
        "ls_max_excess_m": float(np.max(worse)),
        "float32_vs_float64_max_abs_m": float(np.max(np.abs(d32 - d64))),
    }


def report(res: dict) -> None:
    """The table and the comparison lines of ``res`` (:func:`record`)."""
    mixed, free, single, n_dev = res["mixed_faults"], res["fault_free"], res["one_core"], res["mixed_faults"]["devices"]
    m = res["machine"]
    print(f"{m['cpu']}, {m['cores']} cores ({n_dev} devices); float32; best of {res['repeats']} runs; {res['n_exact']:,} targets")
    rows = [("method (sharded by hand unless plain)", "faults", "all cores", "per core", "one-core run")]
    for key in ("nearest_reachable", "is_reachable"):
        for tag, r in (("mixed", mixed), ("all free", free)):
            one = single[key]["targets_per_s"] if (single is not None and tag == "mixed") else None
            rows.append((key, tag, f"{rates(r, key):,.0f}", f"{rates(r, key) / n_dev:,.0f}", "-" if one is None else f"{one:,.0f}"))
    for tag, r in (("plain call, all cores without asking", res["plain_call"]), ("plain call, JAXFDI_CPU=keep (one device)", res["plain_call_keep"])):
        for key in ("nearest_reachable", "is_reachable") if r is not None else ():
            per_core = f"{rates(r, key) / r['devices']:,.0f}" if r["devices"] > 1 else "-"
            rows.append((f"{key}, {tag}", "mixed", f"{rates(r, key):,.0f}", per_core, "-"))
    rows.append(("scipy least_squares trf + bounds", "mixed", "-", f"{res['least_squares_targets_per_s']:,.0f}", "-"))
    w = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for r in rows:
        print("  ".join(c.ljust(w[i]) for i, c in enumerate(r)))
    first = mixed["nearest_reachable"]["first_call_s"]
    print(
        f"targets/s ratio nearest_reachable / least_squares: {res['throughput_ratio']:,.0f}x all cores, {res['throughput_ratio_per_core']:,.0f}x per core (compile {first:.1f} s, not counted)"
    )
    print(f"exact never farther than least_squares: {res['exact_never_larger']} (max exact - ls = {res['max_exact_minus_ls_m']:.2e} m)")
    print(
        f"least_squares non-optimal: {100 * res['ls_nonoptimal_fraction_1e-6']:.1f}% by > 1e-6 m, "
        f"{100 * res['ls_nonoptimal_fraction_1e-3']:.1f}% by > 1e-3 m (worst {res['ls_max_excess_m']:.3f} m)"
    )
    print(f"float32 vs float64 exact distance: max |diff| = {res['float32_vs_float64_max_abs_m']:.2e} m")
    if res["plain_call"] is not None:
        p = res["plain_call"]
        print(f"plain call: {p['devices']} devices, result on {p['result_devices']}, first call {p['nearest_reachable']['first_call_s']:.1f} s")


def main() -> None:
    args = parse_args()
    out_path = Path(args.out) if args.out else RESULTS / ("nearest_quick.json" if args.quick else "nearest.json")

    jaxfdi.configure_cpu()  # one device per core, before JAX starts
    import jax
    import numpy as np

    from jaxfdi import Arm, Lock, nearest_reachable
    from jaxfdi.sim.devices import cpu_name

    arm = Arm()
    mixed, (masks, theta0, targets, d_exact) = exact_rates(args.n, args.chunk, args.seed, args.repeats, "mixed")
    free, _ = exact_rates(args.n, args.chunk, args.seed + 1, args.repeats, "free")
    single = None if args.no_one_core else one_core(args)
    n = mixed["n"]
    plain = None if args.no_plain else plain_call(args, n, {})
    plain_keep = None if args.no_plain else plain_call(args, n, {"JAXFDI_CPU": "keep"})

    # baseline on a subsample, in float64 (its best case)
    rng = np.random.default_rng(args.seed + 2)
    idx = rng.choice(n, size=min(args.n_ls, n), replace=False)
    ls_s, ls_d = least_squares_baseline(arm, masks, theta0, targets, idx)

    # the exact answers of the subsample, recomputed in float64 for the comparison
    jax.config.update("jax_enable_x64", True)
    ex64 = nearest_reachable(arm, Lock(masks[idx], theta0[idx].astype(np.float64)), targets[idx].astype(np.float64))
    machine = {"cpu": cpu_name(), "cores": len(os.sched_getaffinity(0)), "platform": platform.platform(), "jax": jax.__version__, "n_devices": mixed["devices"]}
    res = record(args, machine, mixed, free, single, plain, plain_keep, ls_s, ls_d, np.asarray(ex64.distance), np.asarray(d_exact)[idx])
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(res, indent=2))
    report(res)
    print(f"wrote {out_path}")


if __name__ == "__main__":
    main()
