"""The cost of paper section 5's additions, side by side in one run.

1. The default encoder-only simulation before and after the change: ``simulate`` of this tree
   and of ``--old`` (a checkout from before the fuller fault model), run alternately in fresh
   processes on their own sources, noise off and on; the median of ``--rounds``.
2. On this tree, the same batch with the extra work switched on: the gripper residual and the
   diagnosis (``outputs`` with ``gripper``), the extended fault model (staggered, clearing,
   incipient faults, the mix reading), sensor faults, and all of them; per-step cost relative
   to the default.

    git worktree add /tmp/old <commit>
    python benchmarks/bench_section5.py --old /tmp/old [--scenarios 4096] [--steps 3000] [--rounds 3]

Writes benchmarks/results/section5.json (``--quick``: a small run, ``section5_quick.json``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

from jaxfdi.sim.devices import cpu_name

ROOT = Path(__file__).resolve().parents[1]

CODE = """
import json, time, numpy as np, jax
import jaxfdi
n, steps, case = {n}, {steps}, {case!r}
noise = dict(encoder_noise=2e-4, gripper_noise=1e-3) if case != "noise off" else dict(encoder_noise=0.0, gripper_noise=0.0)
extra, params = {{}}, jaxfdi.default_params()
if case in ("X_g + diagnosis", "all"):
    params = jaxfdi.default_params(outputs=("theta1", "theta2", "theta3", "gripper"))
if case in ("fault model", "all"):
    extra |= dict(partial="both", stagger_range=(0.0, 0.2), clear_fraction=0.3, incipient_fraction=0.3)
if case in ("sensor faults", "all"):
    extra |= dict(sensor_faults=True)
sc = jaxfdi.sample_scenarios(n, seed=0, **noise, **extra)
t0 = time.perf_counter(); jax.block_until_ready(jaxfdi.simulate(sc, params=params, n_steps=steps)); first = time.perf_counter() - t0
best = float("inf")
for _ in range(3):
    t0 = time.perf_counter(); jax.block_until_ready(jaxfdi.simulate(sc, params=params, n_steps=steps)); best = min(best, time.perf_counter() - t0)
print(json.dumps(dict(steps_per_s=n * steps / best, first_call_s=first)))
"""


def measure(tree: Path, n: int, steps: int, case: str) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree / "src"), JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", CODE.format(n=n, steps=steps, case=case)], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--old", type=Path, required=True, help="a checkout from before the change")
    ap.add_argument("--scenarios", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="512 x 1000, 1 round")
    args = ap.parse_args()
    if args.quick:
        args.scenarios, args.steps, args.rounds = 512, 1000, 1
    n, steps = args.scenarios, args.steps
    result = dict(cpu=cpu_name(), cores=os.cpu_count(), scenarios=n, steps=steps, rounds=args.rounds, before_after={}, extras={})
    for case in ("noise off", "noise on"):
        runs = {"old": [], "new": []}
        for _ in range(args.rounds):
            for label, tree in (("old", args.old), ("new", ROOT)):
                runs[label].append(measure(tree, n, steps, case))
        med = {k: statistics.median(r["steps_per_s"] for r in v) for k, v in runs.items()}
        result["before_after"][case] = dict(old=med["old"], new=med["new"], new_over_old=med["new"] / med["old"], runs=runs)
        print(f"default, {case:9s}: old {med['old']:.3g}  new {med['new']:.3g} scen-steps/s  new/old {med['new'] / med['old']:.3f}")
    base = result["before_after"]["noise on"]["new"]
    for case in ("X_g + diagnosis", "fault model", "sensor faults", "all"):
        rate = statistics.median(measure(ROOT, n, steps, case)["steps_per_s"] for _ in range(args.rounds))
        per_step_ns = (1.0 / rate - 1.0 / base) * 1e9 * (os.cpu_count() or 1)
        result["extras"][case] = dict(steps_per_s=rate, relative=rate / base, extra_ns_per_scenario_step_per_core=per_step_ns)
        print(f"{case:16s} {rate:.3g} scen-steps/s = {rate / base:.2f} of the default (noise on); {per_step_ns:+.1f} ns per scenario-step and core")
    out = ROOT / "benchmarks" / "results" / ("section5_quick.json" if args.quick else "section5.json")
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
