"""The cost of each residual generator, side by side in one run, and the batched IMM bank
against filterpy's per-scenario loop on the same recorded runs.

1. ``jaxfdi.simulate`` of one noisy batch (all fault matrices, 5 % mismatch, encoder noise
   2e-4 rad), float32, every core, once per generator at its defaults: the best of 3 runs
   after the first (compile) call; scenario-steps per second and the cost per step relative to
   the paper's observer. On the decoupled servos (``--scenarios``) and on the coupled arm
   (a quarter of them; the observer and the momentum observer also on the rigid model).
2. The IMM bank alone on recorded runs: the measured angles and commands of ``--imm-runs``
   scenarios, replayed through ``residuals.imm_update`` (``jax.vmap`` over scenarios,
   ``lax.scan`` over samples, jit, float32 and float64) and through filterpy's
   ``IMMEstimator`` (a healthy and a blocked ``KalmanFilter`` per joint, the same matrices) in
   a per-scenario, per-joint Python loop on the first ``--filterpy-runs`` scenarios. The
   blocked-mode probabilities agree to 1e-8 (float64); the rate of each is scenario-steps
   (all joints) per second over its own runs.

    python benchmarks/bench_generators.py [--scenarios 4096] [--steps 3000] [--quick]

Writes benchmarks/results/generators.json (generators_quick.json with --quick).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxfdi
import jaxfdi.io
from jaxfdi.core.plant import split
from jaxfdi.residuals import generator_names, imm_init, imm_update
from jaxfdi.sim.devices import cpu_name

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))
from bench_supervisor import timed  # noqa: E402  (first call s, best of the repeats s)


def simulate_rates(n: int, steps: int, plant: str) -> dict:
    sc = jaxfdi.sample_scenarios(n, seed=0, plant=plant, faults=jaxfdi.all_fault_matrices(3)[1:])
    cases = {g: jaxfdi.default_params(generator=g) for g in generator_names()}
    if plant == "rigid":
        cases = {f"{g} (servo model)": p for g, p in cases.items()}
        cases |= {f"{g} (rigid model)": jaxfdi.default_params(generator=g, model="rigid") for g in ("observer", "momentum")}
    out = {}
    for label, params in cases.items():
        first, best = timed(lambda params=params: jaxfdi.simulate(sc, params=params, n_steps=steps).detected, 3)
        out[label] = dict(steps_per_s=n * steps / best, ns_per_step=best / (n * steps) * 1e9, first_call_s=first)
        print(
            f"  {plant:5s} {label:24s} {out[label]['steps_per_s']:.3g} scenario-steps/s ({out[label]['ns_per_step']:.0f} ns), first call {first:.1f} s",
            flush=True,
        )
    ref = next(v["ns_per_step"] for k, v in out.items() if k.startswith("observer"))
    for v in out.values():
        v["cost_vs_observer"] = v["ns_per_step"] / ref
    return out


def recorded_runs(n: int, steps: int):
    """Measured angles ``y (n, N, J)`` and commands ``u (n, N, J)`` of a noisy faulty batch."""
    sc = jaxfdi.sample_scenarios(n, seed=1, faults=jaxfdi.all_fault_matrices(3)[1:])
    _, traj = jaxfdi.simulate(sc, n_steps=steps, record=True)  # float32 signals (memory), replayed in both precisions
    return np.asarray(sc.theta_start, np.float64), np.asarray(traj.measured, np.float64), np.asarray(traj.u, np.float64)


def imm_batch(settings, coeffs, theta0, y, u_prev):
    """The blocked-mode probability (B, N, J) of the batched bank (one jit, vmap, scan)."""

    def one(th0, yy, uu):
        def body(state, x):
            state, p, _ = imm_update(settings, coeffs, state, x[0], x[1])
            return state, p

        return jax.lax.scan(body, imm_init(settings, th0), (yy, uu))[1]

    return jax.vmap(one)(theta0, y, u_prev)


def filterpy_imm(settings, model, theta0, y, u_prev):
    """filterpy's IMMEstimator per scenario and joint: the blocked-mode probability (N, J)."""
    from filterpy.kalman import IMMEstimator, KalmanFilter

    n, n_joints = y.shape
    out = np.empty((n, n_joints))
    p = float(settings.p_switch)
    for j in range(n_joints):
        filters = []
        for f, b, q in (
            (model.a[j], model.b[j][:, None], np.diag([settings.q_theta[j], settings.q_omega[j]])),
            (np.diag([1.0, 0.0]), np.zeros((2, 1)), np.diag([settings.q_theta_blocked[j], settings.q_omega_blocked[j]])),
        ):
            kf = KalmanFilter(dim_x=2, dim_z=1, dim_u=1)
            kf.F, kf.B, kf.Q, kf.H, kf.R = f, b, q, np.array([[1.0, 0.0]]), np.array([[settings.r[j]]])
            kf.x, kf.P = np.array([[theta0[j]], [0.0]]), np.diag([settings.r[j], settings.q_omega[j]])
            filters.append(kf)
        imm = IMMEstimator(filters, np.array([1 - p, p]), np.array([[1 - p, p], [p, 1 - p]]))
        for i in range(n):
            imm.predict(np.array([[u_prev[i, j]]]))
            imm.update(np.array([[y[i, j]]]))
            out[i, j] = imm.mu[1]
    return out


def imm_versus_filterpy(n: int, steps: int, n_filterpy: int) -> dict:
    params = jaxfdi.default_params(generator="imm")
    theta0, y, u = recorded_runs(n, steps)
    u_prev = np.concatenate([np.zeros_like(u[:, :1]), u[:, :-1]], 1)  # the command held over each sample
    out = {}
    fn = jax.jit(imm_batch)
    for dtype in (jnp.float32, jnp.float64) if jax.config.jax_enable_x64 else (jnp.float32,):
        cast = lambda tree, dtype=dtype: jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), tree)  # noqa: E731
        args = (cast(params.generator), cast(split(params.observer.model)), *cast((theta0, y, u_prev)))
        first, best = timed(lambda args=args: fn(*args), 3)
        out[f"jaxfdi {jnp.dtype(dtype).name}"] = dict(steps_per_s=n * steps / best, first_call_s=first, runs=n)
        print(f"  IMM bank, jaxfdi batched {jnp.dtype(dtype).name}: {n * steps / best:.3g} scenario-steps/s ({n} runs)", flush=True)
        if dtype == jnp.float64:
            mine = np.asarray(fn(*args))[:n_filterpy]
    t0 = time.perf_counter()
    theirs = np.stack([filterpy_imm(params.generator, params.observer.model, theta0[b], y[b], u_prev[b]) for b in range(n_filterpy)])
    seconds = time.perf_counter() - t0
    out["filterpy loop"] = dict(steps_per_s=n_filterpy * steps / seconds, runs=n_filterpy, seconds=seconds)
    print(f"  IMM bank, filterpy per-scenario loop: {n_filterpy * steps / seconds:.3g} scenario-steps/s ({n_filterpy} runs)", flush=True)
    if jax.config.jax_enable_x64:
        out["max_abs_difference_float64"] = float(np.max(np.abs(mine - theirs)))
        print(f"  largest |p_blocked difference| (float64): {out['max_abs_difference_float64']:.2e}")
    for k in [k for k in out if k.startswith("jaxfdi")]:
        out[k]["vs_filterpy"] = out[k]["steps_per_s"] / out["filterpy loop"]["steps_per_s"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--imm-runs", type=int, default=512)
    ap.add_argument("--filterpy-runs", type=int, default=4)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    if args.quick:
        args.scenarios, args.steps, args.imm_runs, args.filterpy_runs = 256, 600, 128, 1
    jax.config.update("jax_enable_x64", True)  # float64 available; simulate itself runs in float32
    jaxfdi.configure_cpu()
    result = dict(cpu=cpu_name(), cores=os.cpu_count(), load_average=os.getloadavg(), scenarios=args.scenarios, steps=args.steps)
    print(f"{cpu_name()}, {os.cpu_count()} cores, {len(jax.devices())} devices")
    result["servo"] = simulate_rates(args.scenarios, args.steps, "servo")
    result["rigid"] = simulate_rates(max(args.scenarios // 4, 8), args.steps, "rigid")
    result["imm"] = imm_versus_filterpy(args.imm_runs, args.steps, args.filterpy_runs)
    result["load_average_after"] = os.getloadavg()
    path = BENCH / "results" / ("generators_quick.json" if args.quick else "generators.json")
    jaxfdi.io.save_json(path, result)
    print(f"written {path}")


if __name__ == "__main__":
    main()
