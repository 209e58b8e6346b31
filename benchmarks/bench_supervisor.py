"""Cost of the fault-tolerant supervisor, side by side in one run (issues 4 and 32).

Runs the demo's default batch (4096 scenarios x 3000 steps, all 8 fault matrices) through
``simulate`` with the supervisor off, on (the default: the exact solver as a program of its
own between segments of the scan) and on with ``Supervisor(inline=True)`` (the solver inside
the scan, one program), on with the gripper position among the outputs (fig. 6; where the
tree has it, the diagnosis steers the supervisor and the virtual encoders run), and the
coupled arm's batch (``plant="rigid"``) with the supervisor
off, streamed metrics, float32. Each figure is the best of ``--repeats``
calls after a first one, whose time (compilation included, in this order) is reported too;
``simulate`` includes the exact optimal-error pass. Only public API is used, so
``bench_before_after.py`` runs this script on an older tree as well (without ``inline`` there).
Writes benchmarks/results/supervisor.json (or ``--out``).

    python benchmarks/bench_supervisor.py [--scenarios 4096] [--steps 3000] [--out FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

import jaxfdi


def timed(fn, repeats):
    import jax

    t0 = time.perf_counter()
    out = jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - t0)
    return first, best, out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenarios", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "supervisor.json")
    args = ap.parse_args()
    jaxfdi.configure_cpu()
    from jaxfdi.sim.devices import cpu_name
    from jaxfdi.sim.supervisor import Supervisor

    sc = jaxfdi.sample_scenarios(args.scenarios, seed=0)
    n = args.scenarios * args.steps
    variants = [("supervisor off", None), ("supervisor on", Supervisor())]
    if "inline" in {f.name for f in dataclasses.fields(Supervisor)}:
        variants.append(("supervisor on, inline", Supervisor(inline=True)))
    gripper = jaxfdi.default_params(outputs=("theta1", "theta2", "theta3", "gripper"))
    variants.append(("supervisor on, X_g", Supervisor()))
    rigid = jaxfdi.sample_scenarios(args.scenarios, seed=0, plant="rigid")
    variants.append(("coupled arm, supervisor off", None))  # the plain program of the coupled arm, for comparison
    res = dict(cpu=cpu_name(), scenarios=args.scenarios, steps=args.steps, runs={})
    print(f"{args.scenarios} scenarios x {args.steps} steps, float32, metrics streamed, {res['cpu']}")
    for label, sup in variants:
        batch = rigid if label.startswith("coupled") else sc
        params = gripper if label.endswith("X_g") else None
        first, best, m = timed(lambda sup=sup, batch=batch, p=params: jaxfdi.simulate(batch, params=p, n_steps=args.steps, supervisor=sup), args.repeats)

        row = dict(first_call_s=first, seconds=best, steps_per_s=n / best)
        if sup is not None:
            row.update(replanned=int(np.sum(np.asarray(m.replanned))), mean_final_tip_error_m=float(np.mean(np.asarray(m.final_tip_error))))
        res["runs"][label] = row
        print(f"{label:22s} {n / best:.3g} scenario-steps/s ({best:.3f} s; first call {first:.1f} s)")
    off, on = res["runs"]["supervisor off"]["seconds"], res["runs"]["supervisor on"]["seconds"]
    res["overhead"] = on / off - 1
    print(f"supervisor on: {100 * res['overhead']:.0f} % over the plain run")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=2) + "\n")


if __name__ == "__main__":
    main()
