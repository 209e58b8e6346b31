"""Performance before and after a change: bench_simulate.py and bench_nearest.py of two
checkouts, and this checkout's bench_supervisor.py (public API only) on each checkout's
sources, run alternately on this machine, with the ratios of their key figures.

    git worktree add /tmp/old <commit>
    python benchmarks/bench_before_after.py --old /tmp/old [--rounds 2]

Each checkout runs its own benchmark scripts on its own sources (``PYTHONPATH=<tree>/src``),
one after the other, ``--rounds`` times (old, new, old, new, ...), so slow drifts of the
machine hit both; the median of the rounds is reported. Writes
benchmarks/results/before_after.json.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from jaxfdi.sim.devices import cpu_name

NEW = Path(__file__).resolve().parents[1]
# (label, benchmark, path into its JSON, higher is better); a pair of paths: (old, new)
FIGURES = (
    ("supervised, default (scen-steps/s)", "supervisor", ("runs", "supervisor on", "steps_per_s"), True),
    ("supervised, first call (s)", "supervisor", ("runs", "supervisor on", "first_call_s"), False),
    (
        "supervised, inline solver (scen-steps/s)",
        "supervisor",
        (("runs", "supervisor on", "steps_per_s"), ("runs", "supervisor on, inline", "steps_per_s")),
        True,
    ),
    ("plain, in the supervisor's run (scen-steps/s)", "supervisor", ("runs", "supervisor off", "steps_per_s"), True),
    ("coupled arm, plain (scen-steps/s)", "supervisor", ("runs", "coupled arm, supervisor off", "steps_per_s"), True),
    ("simulate, core model, noise off (scen-steps/s)", "simulate", ("noise_off", "jax", "steps_per_s"), True),
    ("simulate, full model, noise on (scen-steps/s)", "simulate", ("noise_on", "jax", "steps_per_s"), True),
    ("simulate, first call (s)", "simulate", ("noise_on", "jax", "first_call_s"), False),
    ("simulate, 65,536-run peak RSS (MB)", "simulate", ("memory", "peak_rss_mb"), False),
    ("nearest, exact (targets/s)", "nearest", ("exact_targets_per_s",), True),
    ("nearest, compile (s)", "nearest", ("exact_compile_s",), False),
)


def run_tree(tree: Path, work: Path) -> dict:
    """Both benchmarks of ``tree`` on its own sources; their JSON results."""
    env = dict(os.environ, PYTHONPATH=str(tree / "src"), XLA_FLAGS="")
    env.pop("JAX_ENABLE_X64", None)
    out = {}
    subprocess.run([sys.executable, str(tree / "benchmarks" / "bench_simulate.py")], cwd=tree, env=env, check=True, capture_output=True)
    out["simulate"] = json.loads((tree / "benchmarks" / "results" / "simulate.json").read_text())
    path = work / f"nearest_{tree.name}.json"
    subprocess.run([sys.executable, str(tree / "benchmarks" / "bench_nearest.py"), "--out", str(path)], cwd=tree, env=env, check=True, capture_output=True)
    out["nearest"] = json.loads(path.read_text())
    path = work / f"supervisor_{tree.name}.json"
    subprocess.run([sys.executable, str(NEW / "benchmarks" / "bench_supervisor.py"), "--out", str(path)], cwd=tree, env=env, check=True, capture_output=True)
    out["supervisor"] = json.loads(path.read_text())
    return out


def pick(result: dict, bench: str, keys: tuple, which: str) -> float:
    if isinstance(keys[0], tuple):
        keys = keys[which == "new"]
    v = result[bench]
    for k in keys:
        v = v[k]
    return float(v)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--old", type=Path, required=True, help="checkout of the commit to compare with")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--out", type=Path, default=NEW / "benchmarks" / "results" / "before_after.json")
    args = ap.parse_args()
    old = args.old.resolve()
    runs = {"old": [], "new": []}
    with tempfile.TemporaryDirectory() as work:
        for r in range(args.rounds):
            for name, tree in (("old", old), ("new", NEW)):
                print(f"round {r + 1}/{args.rounds}: {name} ({tree})", flush=True)
                runs[name].append(run_tree(tree, Path(work)))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(dict(runs=runs), indent=2))  # the raw runs first: kept if a figure fails
    rows = []
    for label, bench, keys, higher in FIGURES:
        o = statistics.median(pick(x, bench, keys, "old") for x in runs["old"])
        n = statistics.median(pick(x, bench, keys, "new") for x in runs["new"])
        rows.append(dict(figure=label, old=o, new=n, new_over_old=n / o, higher_is_better=higher))
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=old, capture_output=True, text=True).stdout.strip()
    result = dict(cpu=cpu_name(), cores=os.cpu_count(), rounds=args.rounds, old_commit=commit, rows=rows, runs=runs)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    print(f"\n{cpu_name()}, {os.cpu_count()} cores; median of {args.rounds} rounds; old = {commit}, new = working tree")
    w = max(len(r["figure"]) for r in rows)
    print(f"{'figure':{w}}  {'old':>12}  {'new':>12}  new/old")
    for r in rows:
        print(f"{r['figure']:{w}}  {r['old']:12.4g}  {r['new']:12.4g}  {r['new_over_old']:.3f}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
