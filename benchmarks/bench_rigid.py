"""Speed of the coupled rigid-body plant (``sample_scenarios(plant="rigid")``), side by side in one run.

Measures, with the CPU model and the load average:
  * jaxfdi.simulate on the rigid plant, float32, every core (the default set-up: one CPU
    device per core), encoder noise off and on, observer option (a) (the decoupled nominal
    servos as the FDI model) and (b) (the nominal rigid arm): the first call (compile + run,
    and its compile part as JAX reports it through ``jax.monitoring``) and the best of 2-3
    later runs; and observer (a) without noise in a subprocess limited to one core (per-core
    figure);
  * the same on the servo plant (``plant="servo"``, observer (a)), for the cost of the
    coupled plant;
  * a vectorised numpy batch of the same rigid-plant model (benchmarks/rigid_peers.py:
    arrays over scenarios, a loop over samples, RK4 sub-steps with brakes, the closed-form
    chain dynamics entry by entry on (B,) arrays), noise off, one core: observer (a) in float32
    on the full batch and horizon (the brakes engage after the onsets, as in jaxfdi's run),
    observer (a) in float64 and (b) in float32 on the first 300 steps (before most onsets, so
    without the brake masks: a little in numpy's favour);
  * a per-scenario Python loop on pinocchio's ``aba`` with the same integrator, motor,
    friction, controller and observer (float64), on a few scenarios and steps.
Both peers are the model of ``simulate`` to 1e-15 rad in float64 (tests/test_rigid_peers.py);
they leave out encoder noise and the streamed metrics beyond the alarm logic (rigid_peers.py).
A peer's rate is scenario-steps per second over its own run. Prints a table and writes
benchmarks/results/rigid.json (rigid_quick.json with --quick).

    python benchmarks/bench_rigid.py [--scenarios 4096] [--steps 3000] [--quick]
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

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))

NOISE_OFF = dict(encoder_noise=0.0, gripper_noise=0.0)
OBSERVERS = {"a": "servo", "b": "rigid"}  # observer option -> default_params(model=...)
TARGETS = dict(rate=2e6, numpy=10.0, pinocchio=50.0)  # the figures


def scenarios(n, plant, noise):
    return jaxfdi.sample_scenarios(n, seed=1, plant=plant, **({} if noise else NOISE_OFF))


# what JAX reports spending on tracing, lowering and XLA compilation (jax.monitoring events)
COMPILE_EVENTS = ("/jax/core/compile/jaxpr_trace_duration", "/jax/core/compile/jaxpr_to_mlir_module_duration", "/jax/core/compile/backend_compile_duration")


def timed_first_call(fn) -> tuple[float, float]:
    """Runs ``fn()``: ``(wall seconds, seconds JAX spent tracing, lowering and compiling in it)``."""
    import jax

    spent = []
    listener = lambda name, secs, **_: spent.append(secs) if name in COMPILE_EVENTS else None
    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        t0 = time.perf_counter()
        fn()
        wall = time.perf_counter() - t0
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    return wall, sum(spent)


def jax_run(n, steps, plant="rigid", observer="a", noise=False, repeats=2):
    """``jaxfdi.simulate`` in float32: the first call (compile + run, and the compile part as
    JAX reports it) and the best of ``repeats`` later runs."""
    import jax

    scen = scenarios(n, plant, noise)
    params = jaxfdi.default_params(model=OBSERVERS[observer])
    load = os.getloadavg()[0]
    first, compile_s = timed_first_call(lambda: jax.block_until_ready(jaxfdi.simulate(scen, params=params, n_steps=steps)))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(jaxfdi.simulate(scen, params=params, n_steps=steps))
        times.append(time.perf_counter() - t0)
    best = min(times)
    return dict(seconds=best, runs_s=times, first_call_s=first, compile_s=compile_s, steps_per_s=n * steps / best, devices=len(jax.devices()), load_1min=load)


def numpy_run(n, steps, observer="a", dtype="float32"):
    """The vectorised numpy batch (noise off), one run (no compilation to exclude)."""
    import numpy as np
    from rigid_peers import peer_inputs, simulate_numpy

    inp = peer_inputs(scenarios(n, "rigid", False), jaxfdi.default_params(model=OBSERVERS[observer]))
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    simulate_numpy(inp, steps, np.dtype(dtype))
    dt = time.perf_counter() - t0
    return dict(seconds=dt, scenarios=n, steps=steps, dtype=dtype, steps_per_s=n * steps / dt, load_1min=load)


def pinocchio_run(n, steps, observer="a"):
    """The per-scenario pinocchio loop (noise off, float64) on the first ``n`` scenarios of the batch."""
    import pinocchio  # noqa: F401  (imported before the clock starts)
    from rigid_peers import peer_inputs, simulate_pinocchio

    inp = peer_inputs(scenarios(n, "rigid", False), jaxfdi.default_params(model=OBSERVERS[observer]))
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    simulate_pinocchio(inp, steps)
    dt = time.perf_counter() - t0
    return dict(seconds=dt, scenarios=n, steps=steps, dtype="float64", steps_per_s=n * steps / dt, load_1min=load)


ONE_CORE = """
import json, os, sys
sys.path.insert(0, {bench!r})
os.sched_setaffinity(0, {{min(os.sched_getaffinity(0))}})  # one CPU: XLA may run a device's independent kernels on other threads
import jaxfdi
jaxfdi.configure_cpu(1)
import bench_rigid as b
print(json.dumps(b.jax_run({n}, {steps}, plant="rigid", observer="a", noise=False, repeats=3)))
"""


def one_core(n, steps) -> dict:
    env = dict(os.environ, XLA_FLAGS="")
    out = subprocess.run([sys.executable, "-c", ONE_CORE.format(bench=str(BENCH), n=n, steps=steps)], capture_output=True, text=True, env=env, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    from jaxfdi.sim.devices import cpu_name

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenarios", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--numpy-steps", type=int, default=None, help="steps of the numpy batch in float32 with observer (a) (default: --steps)")
    ap.add_argument("--numpy-short-steps", type=int, default=300, help="steps of the other numpy runs (float64; observer (b))")
    ap.add_argument("--loop-scenarios", type=int, default=3, help="scenarios of the pinocchio loop")
    ap.add_argument("--loop-steps", type=int, default=1000, help="steps of the pinocchio loop")
    ap.add_argument("--quick", action="store_true", help="small sizes, for a smoke run")
    args = ap.parse_args()
    if args.quick:
        args.scenarios, args.steps, args.numpy_steps, args.numpy_short_steps, args.loop_scenarios, args.loop_steps = 256, 300, 100, 50, 1, 100
    args.numpy_steps = args.steps if args.numpy_steps is None else args.numpy_steps
    configure_cpu()
    n, steps = args.scenarios, args.steps
    cores = len(os.sched_getaffinity(0))
    res = dict(scenarios=n, steps=steps, dtype="float32", cpus=cores, cpu=cpu_name(), load_average_start=list(os.getloadavg()))
    res["targets"] = TARGETS
    rigid, servo = res["rigid_plant"], res["servo_plant"] = {}, {}
    for obs in ("a", "b"):
        for noise, tag in ((False, "noise_off"), (True, "noise_on")):
            rigid[f"{obs}_{tag}"] = jax_run(n, steps, "rigid", obs, noise, repeats=3 if obs == "a" else 2)
    for noise, tag in ((False, "noise_off"), (True, "noise_on")):
        servo[f"a_{tag}"] = jax_run(n, steps, "servo", "a", noise, repeats=3)
    rigid["a_noise_off_1core"] = one_core(n, steps)
    res["numpy_batch"] = {
        "a_float32": numpy_run(n, args.numpy_steps, "a", "float32"),
        "a_float64": numpy_run(n, args.numpy_short_steps, "a", "float64"),
        "b_float32": numpy_run(n, args.numpy_short_steps, "b", "float32"),
    }
    res["pinocchio_loop"] = {obs: pinocchio_run(args.loop_scenarios, args.loop_steps, obs) for obs in ("a", "b")}
    res["load_average_end"] = list(os.getloadavg())

    # cost of the coupled plant: time per scenario-step against the servo plant (observer (a), same noise)
    res["cost_vs_servo"] = {
        f"{obs}_{tag}": servo[f"a_{tag}"]["steps_per_s"] / rigid[f"{obs}_{tag}"]["steps_per_s"] for obs in ("a", "b") for tag in ("noise_off", "noise_on")
    }
    ratios = {}
    for obs in ("a", "b"):
        ref = rigid[f"{obs}_noise_off"]["steps_per_s"]
        ratios[f"numpy_{obs}_float32"] = ref / res["numpy_batch"][f"{obs}_float32"]["steps_per_s"]
        ratios[f"pinocchio_{obs}"] = ref / res["pinocchio_loop"][obs]["steps_per_s"]
    ratios["numpy_a_float64"] = rigid["a_noise_off"]["steps_per_s"] / res["numpy_batch"]["a_float64"]["steps_per_s"]
    ratios["numpy_a_float32_per_core"] = rigid["a_noise_off_1core"]["steps_per_s"] / res["numpy_batch"]["a_float32"]["steps_per_s"]
    res["ratios"] = ratios
    best = rigid["a_noise_off"]["steps_per_s"]
    res["meets"] = dict(
        rate=best >= TARGETS["rate"], numpy=ratios["numpy_a_float32"] >= TARGETS["numpy"], pinocchio=ratios["pinocchio_a"] >= TARGETS["pinocchio"]
    )

    load = ", ".join(f"{x:.2f}" for x in res["load_average_start"])
    print(f"\ncoupled rigid plant, {n} scenarios x {steps} steps, float32, metrics streamed; {cpu_name()}, {cores} cores; load average at start {load}")
    nps, lp = {k: f"{n} x {r['steps']}" for k, r in res["numpy_batch"].items()}, f"{args.loop_scenarios} x {args.loop_steps}"
    head = f"{'implementation':64s} {'scenario-steps/s':>17s} {'first call':>11s} {'jaxfdi (noise off) is':>22s}"
    for obs, title in (("a", "observer (a): decoupled servo model"), ("b", "observer (b): nominal rigid arm as the FDI model")):
        ref = rigid[f"{obs}_noise_off"]["steps_per_s"]
        devices = rigid[f"{obs}_noise_off"]["devices"]
        rows = [
            (f"jaxfdi.simulate, noise off, every core ({devices} devices)", rigid[f"{obs}_noise_off"]),
            ("jaxfdi.simulate, encoder noise on, every core", rigid[f"{obs}_noise_on"]),
        ]
        if obs == "a":
            rows.append(("jaxfdi.simulate, noise off, one core", rigid["a_noise_off_1core"]))
            rows.append((f"numpy batch, float32, one core ({nps['a_float32']})", res["numpy_batch"]["a_float32"]))
            rows.append((f"numpy batch, float64, one core ({nps['a_float64']})", res["numpy_batch"]["a_float64"]))
        else:
            rows.append((f"numpy batch, float32, one core ({nps['b_float32']})", res["numpy_batch"]["b_float32"]))
        rows.append((f"per-scenario loop on pinocchio aba, float64 ({lp})", res["pinocchio_loop"][obs]))
        print(f"\n{title}\n{head}")
        for name, r in rows:
            first = f"{r['first_call_s']:10.1f}s" if "first_call_s" in r else f"{'':11s}"
            print(f"{name:64s} {r['steps_per_s']:17.3g} {first} {ref / r['steps_per_s']:21.2f}x")
    print(f"\nservo plant (observer (a)), for the cost of the coupled plant\n{head}")
    for tag, name in (("noise_off", "noise off"), ("noise_on", "encoder noise on")):
        r = servo[f"a_{tag}"]
        print(f"{'jaxfdi.simulate, servo plant, ' + name + ', every core':64s} {r['steps_per_s']:17.3g} {r['first_call_s']:10.1f}s")
    cost = res["cost_vs_servo"]
    print("time per step against the servo plant (observer (a)): " + ", ".join(f"rigid ({k[0]}) {k[2:].replace('_', ' ')} {v:.1f}x" for k, v in cost.items()))
    print(
        "compile (tracing, lowering, XLA, inside the first call): "
        + ", ".join(
            f"{p} {k.replace('_', ' ')} {r['compile_s']:.1f} s" for p, d in (("rigid", rigid), ("servo", servo)) for k, r in d.items() if "1core" not in k
        )
    )
    m = res["meets"]
    print(
        f"issue targets: >= {TARGETS['rate']:.0e} scenario-steps/s: {best:.3g} ({'met' if m['rate'] else 'not met'}); "
        f">= {TARGETS['numpy']:.0f}x numpy: {ratios['numpy_a_float32']:.1f}x ({'met' if m['numpy'] else 'not met'}); "
        f">= {TARGETS['pinocchio']:.0f}x pinocchio: {ratios['pinocchio_a']:.0f}x ({'met' if m['pinocchio'] else 'not met'})"
    )
    print("load average at end: " + ", ".join(f"{x:.2f}" for x in res["load_average_end"]))
    out = BENCH / "results" / ("rigid_quick.json" if args.quick else "rigid.json")
    jaxfdi.io.save_json(out, res)
    print(f"written {out}")


if __name__ == "__main__":
    main()
