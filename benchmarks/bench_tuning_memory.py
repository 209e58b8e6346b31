"""Peak memory and time of one tuning gradient (objective + grad) at a given minibatch.

Each configuration runs in a fresh subprocess (``resource.getrusage`` peak RSS of that
process, so the numbers do not mix): ``python benchmarks/bench_tuning_memory.py
[--scenarios 1024] [--steps 3000 1500] [--devices 2]``. Results go to
``experiments/results/gain_tuning/memory.json``. With checkpointed blocks the peak should
barely grow with the horizon.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

CHILD = r"""
import json, resource, sys, time
import jaxfdi
jaxfdi.configure_cpu(int(sys.argv[3]))
import jax, jax.numpy as jnp, numpy as np, dataclasses
from jaxfdi import tuning
from jaxfdi.sim.run import cast_floats
from jaxfdi.sim.devices import scenario_mesh, shard_scenarios
n, steps, block = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[4])
base = jaxfdi.default_params()
settings = cast_floats(tuning.make_settings(base), jnp.float32)
n_free = n // 4  # as tune(): a quarter fault-free (thresholds), the rest faulty (delay)
def batch(k, seed, faults):
    sc = jaxfdi.sample_scenarios(k, seed=seed, faults=faults)
    sc = cast_floats(dataclasses.replace(sc, seed=np.asarray(sc.seed).astype(np.uint32)), jnp.float32)
    return shard_scenarios(sc, scenario_mesh()) if len(jax.devices()) > 1 else sc
faulty = batch(n - n_free, 0, jaxfdi.all_fault_matrices(3)[1:])
free = batch(n_free, 1, np.zeros((1, 3)))
f = jax.jit(tuning.objective_and_grad, static_argnums=(4, 5, 6))
lp = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), tuning.to_log(base))
args = (cast_floats(base, jnp.float32), faulty, free, settings, steps, 5, block, lp)
rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
t0 = time.perf_counter(); jax.block_until_ready(f(*args)); first = time.perf_counter() - t0
t0 = time.perf_counter(); (v, terms), g = jax.block_until_ready(f(*args)); second = time.perf_counter() - t0
print(json.dumps(dict(scenarios=n, steps=steps, block=block, devices=len(jax.devices()), compile_and_first_s=first, step_s=second,
                      objective=float(v), peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, rss_before_mb=rss0)))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=1024)
    ap.add_argument("--steps", type=int, nargs="+", default=[3000, 1500])
    ap.add_argument("--devices", type=int, default=2)
    ap.add_argument("--block", type=int, default=64)
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "experiments/results/gain_tuning/memory.json")
    a = ap.parse_args()
    rows = []
    for steps in a.steps:
        out = subprocess.run(
            [sys.executable, "-c", CHILD, str(a.scenarios), str(steps), str(a.devices), str(a.block)], capture_output=True, text=True, check=True
        )
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
        print(json.dumps(rows[-1]))
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
