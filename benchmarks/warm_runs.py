"""Cold and warm command runs: ``jaxfdi demo`` and a short ``jaxfdi tune``, each in a fresh
process with a cache folder of its own (``$JAXFDI_CACHE``: XLA's executables and the saved
programs, ``jaxfdi.compilecache``), first with the folder empty (cold), then twice more (warm).

    python benchmarks/warm_runs.py [--before SRC] [--rounds 1] [--only demo|tune]

With ``--before SRC`` (the ``src`` folder of another checkout, e.g. a ``git worktree`` of an
earlier commit) every run is made for both trees, alternately, so the machine's drift meets
both alike. Names the CPU; writes benchmarks/results/warm_runs.json.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from jaxfdi.sim.devices import cpu_name

OUT = Path(__file__).resolve().parent / "results" / "warm_runs.json"
COMMANDS = {
    "demo": ["demo", "--out", "{out}"],
    "tune": "tune --iterations 8 --batch-size 8 --steps 300 --calibration-runs 600 --false-alarm-rate 0.02 --eval-scenarios 8 --no-progress --out {out}/t.json".split(),
}


def timed(command: str, src: str | None, cache: Path, work: Path) -> float:
    """Seconds of one ``jaxfdi COMMAND`` in a fresh process (``src`` first on the path)."""
    out = work / "out"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    env = dict(os.environ, JAXFDI_CACHE=str(cache), JAX_PLATFORMS="cpu")
    if src:
        env["PYTHONPATH"] = src
    argv = [a.replace("{out}", str(out)) for a in COMMANDS[command]]
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "jaxfdi.cli", *argv], capture_output=True, text=True, env=env)
    seconds = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"jaxfdi {' '.join(argv)} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return seconds


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--before", help="the src folder of the tree to compare with")
    ap.add_argument("--rounds", type=int, default=1, help="cold + 2 warm runs per round and tree")
    ap.add_argument("--only", choices=sorted(COMMANDS), help="one command only")
    args = ap.parse_args(argv)
    if args.rounds < 1:
        ap.error(f"--rounds must be >= 1, got {args.rounds}")
    trees = {"now": None} if args.before is None else {"before": str(Path(args.before).resolve()), "now": None}
    commands = [args.only] if args.only else sorted(COMMANDS)
    runs: dict = {c: {t: {"cold": [], "warm": []} for t in trees} for c in commands}
    with tempfile.TemporaryDirectory() as tmp:
        for command in commands:
            for r in range(args.rounds):
                caches = {t: Path(tmp) / f"{command}-{t}-{r}" / "cache" for t in trees}
                for kind in ("cold", "warm", "warm"):
                    for tree, src in trees.items():  # alternately
                        s = timed(command, src, caches[tree], caches[tree].parent)
                        runs[command][tree][kind].append(round(s, 2))
                        print(f"{command} {tree} {kind}: {s:.1f} s", flush=True)
    result = dict(cpu=cpu_name(), cores=os.cpu_count(), commands={c: " ".join(COMMANDS[c]) for c in commands}, runs=runs)
    OUT.parent.mkdir(exist_ok=True)
    OUT.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
