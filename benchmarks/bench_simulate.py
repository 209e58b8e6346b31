"""Side-by-side speed of the streamed-metrics simulation, in one run.

Compares, on the same model in float32, with encoder noise off (the core model) and on (the
full model: noise, the noise-free observer twin, every streamed metric):
  * jaxfdi.simulate as a script gets it (every core: one CPU device per core, the scenario
    axis sharded over them), and in a subprocess limited to one core (per-core figure);
  * the same in a subprocess with ``JAXFDI_CPU=keep`` (XLA's default CPU set-up: one device,
    threaded kernels);
  * the loop a user would write in numba (benchmarks/numba_loop.py: ``prange`` over
    scenarios, scalar code inside), on every core and on one thread;
  * a vectorised plain-numpy batch (tests/reference_numpy.py: loop over samples, arrays
    over scenarios, the same model and the same streamed metrics), one core;
  * a per-scenario Python loop with scipy (``scipy.signal.cont2discrete`` per scenario,
    numpy vectors over the 3 joints), as a user would write without batching.
Also: first-call compile time, and peak memory of a 65,536 x 3000 metrics-only run
(subprocess, ru_maxrss). Prints a table and writes benchmarks/results/simulate.json with the
CPU model.

    python benchmarks/bench_simulate.py [--scenarios 4096] [--steps 3000] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import jaxfdi
import jaxfdi.io
from jaxfdi import configure_cpu

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))


def jax_run(n, steps, repeats=3, noise=True):
    import jax

    scen = jaxfdi.sample_scenarios(n, seed=1, **({} if noise else NOISE_OFF))
    t0 = time.perf_counter()
    jax.block_until_ready(jaxfdi.simulate(scen, n_steps=steps))
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(jaxfdi.simulate(scen, n_steps=steps))
        times.append(time.perf_counter() - t0)
    best = min(times)
    return dict(seconds=best, first_call_s=first, steps_per_s=n * steps / best, devices=len(jax.devices()))


NOISE_OFF = dict(encoder_noise=0.0, gripper_noise=0.0)


def numpy_batch(n, steps, noise=True):
    import numpy as np
    from reference_numpy import scenario_inputs, simulate_numpy

    p = jaxfdi.default_params()
    sc = jaxfdi.sample_scenarios(n, seed=1, **({} if noise else NOISE_OFF))
    s = scenario_inputs(sc)
    t0 = time.perf_counter()
    simulate_numpy(
        s,
        None,
        p.dt,
        p.controller.kp,
        p.controller.ki,
        p.controller.u_max,
        p.observer.k_r,
        p.observer.k_i,
        p.observer.model.a,
        p.observer.model.b,
        p.detector.threshold,
        int(p.detector.hold),
        steps,
        dtype=np.float32,
        record=False,
    )
    dt = time.perf_counter() - t0
    return dict(seconds=dt, steps_per_s=n * steps / dt)


def scipy_loop(n, steps):
    """Per-scenario loop: discretise each scenario's servos with scipy, then step in Python."""
    import numpy as np
    import scipy.signal

    p = jaxfdi.default_params()
    rng = np.random.default_rng(0)
    dt = float(p.dt)
    kp, ki, umax = (np.asarray(getattr(p.controller, k), np.float32) for k in ("kp", "ki", "u_max"))
    kr, kint, h = np.asarray(p.observer.k_r, np.float32), np.asarray(p.observer.k_i, np.float32), np.asarray(p.detector.threshold, np.float32)
    t0 = time.perf_counter()
    for _ in range(n):
        tau = np.array([0.05, 0.04, 0.03]) * (1 + rng.uniform(-0.05, 0.05, 3))
        gain = np.array([1.0, 1.2, 1.5]) * (1 + rng.uniform(-0.05, 0.05, 3))
        mats = []
        for tj, gj in zip(tau, gain):
            ad, bd, *_ = scipy.signal.cont2discrete((np.array([[0, 1], [0, -1 / tj]]), np.array([[0], [gj / tj]]), np.eye(2), np.zeros((2, 1))), dt)
            mats.append((ad.astype(np.float32), bd[:, 0].astype(np.float32)))
        ad = np.stack([m[0] for m in mats])
        bd = np.stack([m[1] for m in mats])
        am, bm = np.asarray(p.observer.model.a, np.float32), np.asarray(p.observer.model.b, np.float32)
        start, goal = rng.uniform(0, 1.5, 3).astype(np.float32), rng.uniform(0, 1.5, 3).astype(np.float32)
        x = np.stack([start, np.zeros(3, np.float32)], -1)
        xm = x.copy()
        z = np.zeros(3, np.float32)
        q = np.zeros(3, np.float32)
        count = np.zeros(3, int)
        alarm = np.full(3, -1)
        k = np.array([0, 1, 0], np.float32)
        for i in range(steps):
            t = i * dt
            y = x[:, 0] + np.float32(2e-4) * rng.standard_normal(3, dtype=np.float32)
            s = min(max((t - 0.1) / 1.5, 0.0), 1.0)
            v = start + (goal - start) * (s**3 * (10 - 15 * s + 6 * s * s))
            e = v - y
            raw = kp * e + ki * z
            u = np.clip(raw, -umax, umax)
            z = z + np.where(((raw > umax) & (e > 0)) | ((raw < -umax) & (e < 0)), 0, dt * e)
            xc1 = kr * (y - xm[:, 0]) + kint * q
            q = q + dt * (y - xm[:, 0])
            kk = k if t >= 0.8 else 0 * k
            free = np.einsum("jab,jb->ja", ad, x) + bd * u[:, None]
            x = (1 - kk)[:, None] * free + kk[:, None] * np.stack([x[:, 0], np.zeros(3, np.float32)], -1)
            xm = np.einsum("jab,jb->ja", am, xm) + bm * (u + xc1)[:, None]
            count = np.where(np.abs(xc1) > h, count + 1, 0)
            alarm = np.where((count >= 5) & (alarm < 0), i, alarm)
    dt_total = time.perf_counter() - t0
    return dict(seconds=dt_total, scenarios=n, steps_per_s=n * steps / dt_total)


def subprocess_json(code: str, env_extra: dict) -> dict:
    env = dict(os.environ, **env_extra)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


JAX_CODE = """
import json, sys
sys.path.insert(0, {bench!r})
import jaxfdi
{setup}
import bench_simulate as b
print(json.dumps(b.jax_run({n}, {steps}, repeats=2, noise={noise})))
"""

MEMORY_CODE = """
import json, resource, time, jax
import jaxfdi
import jaxfdi.io
jaxfdi.configure_cpu()
sc = jaxfdi.sample_scenarios({n}, seed=3)
t0 = time.perf_counter()
m = jaxfdi.simulate(sc, n_steps={steps})
jax.block_until_ready(m)
print(json.dumps(dict(seconds=time.perf_counter() - t0, peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)))
"""


def main():
    from numba_loop import bench_numba

    from jaxfdi.sim.devices import cpu_name

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenarios", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--loop-scenarios", type=int, default=3, help="scenarios for the per-scenario scipy loop")
    ap.add_argument("--memory-scenarios", type=int, default=65536)
    ap.add_argument("--quick", action="store_true", help="small sizes, for a smoke run")
    args = ap.parse_args()
    if args.quick:
        args.scenarios, args.steps, args.loop_scenarios, args.memory_scenarios = 512, 500, 1, 2048
    configure_cpu()
    n, steps = args.scenarios, args.steps
    cores = len(os.sched_getaffinity(0))
    results = {"scenarios": n, "steps": steps, "cpus": cores, "cpu": cpu_name()}
    bench = str(Path(__file__).parent)

    def sub(noise, setup, env):
        return subprocess_json(JAX_CODE.format(bench=bench, n=n, steps=steps, noise=noise, setup=setup), env)

    for noise, tag in ((False, "noise_off"), (True, "noise_on")):
        r = results[tag] = {}
        r["jax"] = jax_run(n, steps, noise=noise)
        # pinned to one CPU: XLA may run independent kernels of one device on other threads
        r["jax_1core"] = sub(noise, "import os\nos.sched_setaffinity(0, {min(os.sched_getaffinity(0))})\njaxfdi.configure_cpu(1)", {"XLA_FLAGS": ""})
        r["jax_xla_defaults"] = sub(noise, "", {"XLA_FLAGS": "", "JAXFDI_CPU": "keep"})
        r["numba"] = bench_numba(n, steps, noise=noise)
        r["numba_1thread"] = bench_numba(n, steps, threads=1, noise=noise)
        r["numpy_batch"] = numpy_batch(n, steps, noise=noise)
    results["scipy_loop"] = scipy_loop(args.loop_scenarios, steps)
    results["memory"] = subprocess_json(MEMORY_CODE.format(n=args.memory_scenarios, steps=steps), {})
    results["memory"]["scenarios"] = args.memory_scenarios
    print(f"\n{n} scenarios x {steps} steps, float32, metrics streamed; {cpu_name()}, {cores} cores")
    for tag, title in (("noise_off", "core model, encoder noise off"), ("noise_on", "full model: encoder noise, observer twin, every metric")):
        r = results[tag]
        j = r["jax"]["steps_per_s"]
        rows = [
            (f"jaxfdi.simulate, every core ({r['jax']['devices']} devices)", r["jax"]["steps_per_s"]),
            ("jaxfdi.simulate, one core", r["jax_1core"]["steps_per_s"]),
            ("jaxfdi.simulate, XLA CPU defaults (JAXFDI_CPU=keep)", r["jax_xla_defaults"]["steps_per_s"]),
            (f"numba prange loop, every core ({r['numba']['threads']} threads)", r["numba"]["steps_per_s"]),
            ("numba loop, one thread", r["numba_1thread"]["steps_per_s"]),
            ("numpy vectorised batch (one core)", r["numpy_batch"]["steps_per_s"]),
        ]
        if tag == "noise_on":
            rows.append(("per-scenario loop (scipy)", results["scipy_loop"]["steps_per_s"]))
        print(f"\n{title}")
        print(f"{'implementation':56s} {'scenario-steps/s':>17s} {'jaxfdi (every core) is':>23s}")
        for name, rate in rows:
            print(f"{name:56s} {rate:17.3g} {j / rate:22.2f}x")
        print(
            f"per core: jaxfdi / numpy batch = {r['jax_1core']['steps_per_s'] / r['numpy_batch']['steps_per_s']:.1f}x, jaxfdi / numba = {r['jax_1core']['steps_per_s'] / r['numba_1thread']['steps_per_s']:.2f}x"
        )
        print(f"first call (compile + run): {r['jax']['first_call_s']:.2f} s")
    mem = results["memory"]
    print(f"{mem['scenarios']} x {steps} metrics-only: {mem['seconds']:.1f} s, peak RSS {mem['peak_rss_mb']:.0f} MB")
    out = Path(__file__).parent / "results" / ("simulate_quick.json" if args.quick else "simulate.json")
    jaxfdi.io.save_json(out, results)
    print(f"written {out}")


if __name__ == "__main__":
    main()
