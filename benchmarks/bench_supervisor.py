"""Per-step cost of the fault-tolerant supervisor, side by side in one run (issue 4).

Runs the demo's default batch (4096 scenarios x 3000 steps, all 8 fault matrices) with the
supervisor off and on, streamed metrics, float32, after compiling both; reports the
scenario-steps per second and the overhead of the re-plans. Writes
benchmarks/results/supervisor.json.

    python benchmarks/bench_supervisor.py [--scenarios 4096] [--steps 3000]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jaxfdi
import jaxfdi.io


def timed(fn, repeats):
    import jax

    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - t0)
    return first, best


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenarios", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    jaxfdi.configure_cpu()
    from jaxfdi.sim.run import run_batch
    from jaxfdi.sim.supervisor import Supervisor

    sc = jaxfdi.sample_scenarios(args.scenarios, seed=0)
    arm, params = jaxfdi.Arm(), jaxfdi.default_params()
    import jax.numpy as jnp

    # run_batch: the simulation alone (simulate() adds the exact optimal-error pass, timed apart)
    plain = timed(lambda: run_batch(arm, params, sc, args.steps, False, jnp.float32)[0], args.repeats)
    sup = timed(lambda: run_batch(arm, params, sc, args.steps, False, jnp.float32, supervisor=Supervisor())[0], args.repeats)
    metrics = run_batch(arm, params, sc, args.steps, False, jnp.float32, supervisor=Supervisor())[0]
    opt = timed(lambda: jaxfdi.with_optimal_error(metrics, sc, arm).optimal_tip_error, args.repeats)
    n = args.scenarios * args.steps
    res = dict(
        scenarios=args.scenarios,
        steps=args.steps,
        plain=dict(first_call_s=plain[0], seconds=plain[1], steps_per_s=n / plain[1]),
        supervised=dict(first_call_s=sup[0], seconds=sup[1], steps_per_s=n / sup[1], replanned=int(metrics.replanned.sum())),
        optimal_error_pass=dict(first_call_s=opt[0], seconds=opt[1]),
        overhead=sup[1] / plain[1] - 1,
    )
    print(f"{args.scenarios} scenarios x {args.steps} steps, float32, metrics streamed")
    print(f"supervisor off: {res['plain']['steps_per_s']:.3g} scenario-steps/s (first call {plain[0]:.1f} s)")
    print(
        f"supervisor on:  {res['supervised']['steps_per_s']:.3g} scenario-steps/s (first call {sup[0]:.1f} s), {res['supervised']['replanned']} scenarios re-planned"
    )
    print(f"re-plan overhead per step: {100 * res['overhead']:.1f} %; exact optimal-error pass {opt[1]:.3f} s (first call {opt[0]:.1f} s)")
    jaxfdi.io.save_json(Path(__file__).parent / "results" / "supervisor.json", res)


if __name__ == "__main__":
    main()
