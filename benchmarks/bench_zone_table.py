"""The paper's step-1 database against the exact on-demand solver, in one run (issue 30, item 4).

Ivanescu et al. store the fault zones' borders and claim shorter control times and less memory.
This script measures, for stored tables of three sizes (``jaxfdi.kinematics.build_zone_table``)
and the exact solver (``nearest_reachable``):

- memory: the table's bytes (the exact solver stores nothing), and the bytes the border arcs
  alone (``zone_arcs``) would take on the same grid of blocking angles;
- time per re-plan: one supervisor tick's answers (64 slots, one device, jitted, median of
  repeated calls, the two alternated) and the throughput on 1e5 queries;
- answer error against the exact solver on 20,000 queries the tables were not built from
  (uniform targets over the workspace's bounding box, one joint blocked at a uniform angle):
  reachability disagreements and the excess distance to the target, stored answer alone and
  refined;
- the supervised demo batch (``sample_scenarios(seed=1)``, 1024 x 3000, float32) run with
  each: the same decisions, the share of re-planned runs ending over 1 mm beyond the best
  reachable point, steady seconds.

Writes benchmarks/results/zone_table.json (or ``--out``).

    python benchmarks/bench_zone_table.py [--quick] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

import jaxfdi

SIZES = ((19, 32), (46, 64), (91, 128))  # (blocking angles per joint, cells per side)


def median_time(fn, repeats):
    import jax

    jax.block_until_ready(fn())
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def queries(arm, n, seed):
    from jaxfdi.kinematics import workspace_box

    rng = np.random.default_rng(seed)
    mask = np.eye(3, dtype=bool)[rng.integers(0, 3, n)]
    theta0 = rng.uniform(np.asarray(arm.lower), np.asarray(arm.upper), (n, 3))
    lo, hi = workspace_box(arm)
    current = np.broadcast_to(0.5 * (np.asarray(arm.lower) + np.asarray(arm.upper)), (n, 3))
    return tuple(np.asarray(x, np.float32) for x in (mask, theta0, rng.uniform(lo, hi, (n, 2)), current))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small tables, batches and repeats (a smoke run)")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "zone_table.json")
    args = ap.parse_args()
    jaxfdi.configure_cpu()
    import jax

    from jaxfdi.kinematics import build_zone_table, table_nearest, zone_arcs
    from jaxfdi.sim.devices import cpu_name
    from jaxfdi.sim.supervisor import Supervisor

    arm = jaxfdi.Arm()
    sizes = ((6, 8), (10, 16)) if args.quick else SIZES
    n_err, n_big, repeats = (2000, 4096, 20) if args.quick else (20000, 100_000, 200)
    res = dict(cpu=cpu_name(), devices=jax.local_device_count(), error_queries=n_err, tables={})
    print(f"{res['cpu']}, {res['devices']} devices, float32")

    def exact(mask, theta0, target, current):
        r = jaxfdi.nearest_reachable(arm, jaxfdi.Lock(mask, theta0), target, current)
        return r.theta, r.reachable, r.distance

    def stored(refine):
        def fn(table, mask, theta0, target, current):  # the table an argument, not a constant
            r, _ = table_nearest(table, arm, jaxfdi.Lock(mask, theta0), target, refine=refine)
            return r.theta, r.reachable, r.distance

        return fn

    dev = jax.local_devices()[0]
    slots = jax.device_put(queries(arm, 64, seed=5), dev)  # one tick's slots on one device
    big = jax.device_put(queries(arm, n_big, seed=6), dev)
    held = queries(arm, n_err, seed=7)
    ex_jit = jax.jit(exact)
    ex = jax.device_get(ex_jit(*held))
    reach = np.asarray(ex[1])
    for G, N in sizes:
        t0 = time.perf_counter()
        table = build_zone_table(arm, G, N)
        build_s = time.perf_counter() - t0
        table = jax.device_put(table, dev)
        arcs = zone_arcs(arm, jaxfdi.Lock(np.eye(3, dtype=bool)[:, None, :].repeat(G, 1), np.asarray(table.angles)[:, :, None].repeat(3, 2)))
        row = dict(
            angles=G,
            cells=N,
            table_bytes=table.nbytes,
            border_arc_bytes=int(sum(np.asarray(x).nbytes for x in jax.tree_util.tree_leaves(arcs))),
            build_s=build_s,
        )
        for refine in (0, 6):
            fn = jax.jit(stored(refine))
            got = jax.device_get(fn(table, *held))
            excess = np.asarray(got[2]) - np.asarray(ex[2])
            # alternated with the exact solver, same hour, same device
            t_tab, t_ex, thr_tab, thr_ex = [], [], [], []
            for _ in range(3):
                t_tab.append(median_time(lambda fn=fn, t=table: fn(t, *slots), repeats))
                t_ex.append(median_time(lambda: ex_jit(*slots), repeats))
                thr_tab.append(n_big / median_time(lambda fn=fn, t=table: fn(t, *big), 3))
                thr_ex.append(n_big / median_time(lambda: ex_jit(*big), 3))
            row[f"refine_{refine}"] = dict(
                reach_disagree=float(np.mean(np.asarray(got[1]) != reach)),
                excess_reachable_mm=[float(v) for v in np.percentile(excess[reach], [50, 99, 100]) * 1e3],
                excess_unreachable_mm=[float(v) for v in np.percentile(excess[~reach], [50, 99, 100]) * 1e3],
                replan_64_us=1e6 * statistics.median(t_tab),
                replan_64_exact_us=1e6 * statistics.median(t_ex),
                queries_per_s=statistics.median(thr_tab),
                queries_per_s_exact=statistics.median(thr_ex),
            )
            r = row[f"refine_{refine}"]
            print(
                f"table {G:3d} x {N:3d}^2 ({table.nbytes / 1e6:6.2f} MB, arcs {row['border_arc_bytes'] / 1e3:.0f} kB, built in {build_s:.1f} s), refine {refine}:"
                f" reachability wrong {100 * r['reach_disagree']:.2f} %, excess p50/p99/max reachable {r['excess_reachable_mm'][0]:.3g}/{r['excess_reachable_mm'][1]:.3g}/{r['excess_reachable_mm'][2]:.3g} mm,"
                f" unreachable {r['excess_unreachable_mm'][0]:.3g}/{r['excess_unreachable_mm'][1]:.3g}/{r['excess_unreachable_mm'][2]:.3g} mm;"
                f" 64 re-plans {r['replan_64_us']:.0f} us (exact {r['replan_64_exact_us']:.0f} us), {r['queries_per_s']:.3g}/s (exact {r['queries_per_s_exact']:.3g}/s)"
            )
        res["tables"][f"{G}x{N}"] = row

    # the supervised demo batch, exact and with the middle table, alternated
    G, N = sizes[min(1, len(sizes) - 1)]
    table = build_zone_table(arm, G, N)
    sc = jaxfdi.sample_scenarios(256 if args.quick else 1024, seed=1)
    steps = 3000
    runs = {"exact": Supervisor(), f"table {G}x{N}": Supervisor(table=table)}
    times = {k: [] for k in runs}
    out = {}
    for _ in range(2 if args.quick else 3):
        for k, sup in runs.items():
            out[k] = jax.block_until_ready(jaxfdi.simulate(sc, n_steps=steps, supervisor=sup))  # the first round compiles
            t0 = time.perf_counter()
            out[k] = jax.block_until_ready(jaxfdi.simulate(sc, n_steps=steps, supervisor=sup))
            times[k].append(time.perf_counter() - t0)
    sup_rows = {}
    base = out["exact"]
    for k, m in out.items():
        rep = np.asarray(m.replanned)
        sup_rows[k] = dict(
            seconds=statistics.median(times[k]),
            replanned=int(rep.sum()),
            alarm_unreachable=int(np.sum(np.asarray(m.alarm_unreachable))),
            same_alarm_as_exact=float(np.mean(np.asarray(m.alarm_unreachable) == np.asarray(base.alarm_unreachable))),
            excess_over_1mm=float(np.mean(np.asarray(m.excess_error)[rep] > 1e-3)),
            mean_final_tip_error_mm=float(1e3 * np.mean(np.asarray(m.final_tip_error)[rep])),
        )
        s = sup_rows[k]
        print(
            f"supervised {len(rep)} x {steps}, {k:14s}: {s['seconds']:.3f} s, {s['replanned']} re-planned, alarms {s['alarm_unreachable']}"
            f" ({100 * s['same_alarm_as_exact']:.1f} % as exact), excess > 1 mm in {100 * s['excess_over_1mm']:.1f} %"
        )
    res["supervised"] = dict(scenarios=len(np.asarray(base.replanned)), steps=steps, runs=sup_rows)
    if not args.quick:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(res, indent=2) + "\n")
    return res


if __name__ == "__main__":
    main()
