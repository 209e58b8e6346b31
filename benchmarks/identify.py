"""Identification by gradients against a derivative-free fit and least squares, at an equal budget
of model evaluations, in one run (issue 31).

1. Servo: closed-loop recordings of jaxfdi's own simulator (one servo arm 10-25 % off the
   nominal servos, encoder noise 2e-4 rad; ``--recordings`` of ``--seconds``, one more held
   out), the loss of ``jaxfdi.identify.fit_servo`` (0.25 s shooting windows, the initial states
   eliminated) in ``(log tau, log K)`` from the nominal servos, minimised by
   - jaxfdi's L-BFGS (optax; a value with its gradient counts 2 model evaluations),
   - ``scipy.optimize.least_squares`` (trf) on the same residuals, the Jacobian by jax forward
     mode (``P`` evaluations: one tangent per parameter),
   - CMA-ES (``cmaes``; one evaluation per candidate),
   - jaxfdi's Levenberg-Marquardt (the same residuals' Jacobian by forward mode, ``P + 1``
     evaluations; a trial point one),
   at the budget ``B`` = the evaluations L-BFGS spent to converge, and CMA-ES also at ``10 B``
   (``--cmaes-factor``).
2. Rigid arm: torque recordings of jaxfdi's coupled arm (``--rigid-recordings`` of 2.5 s, one
   more held out), the loss of ``jaxfdi.identify.fit_rigid`` in its 18 mechanical parameters,
   L-BFGS and Levenberg-Marquardt against CMA-ES at the same ``B`` (and ``10 B``).

Per method: the largest relative error of ``tau``, ``K`` (servo), the validation RMS error
(servo: rad, the held-out recording in windows; rigid: torque RMS error over torque RMS), the
evaluations spent and the wall clock of a warm run (compiled first); per gradient method the
speed-up to the validation error CMA-ES reached at ``B`` (the gradient fit's time to it: the
shortest of runs with doubling budgets that gets there, CMA-ES's: its own run); and the time
CMA-ES at ``10 B`` takes to come within 1 % of L-BFGS's converged validation error, over the
gradient fit's time to the same error (its shortest run that gets there; inf: never).

    python benchmarks/identify.py [--quick] [--out FILE]

Writes benchmarks/results/identify.json (identify_quick.json with --quick).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import scipy.optimize

import jaxfdi
import jaxfdi.io
from jaxfdi import data
from jaxfdi.dynamics import motor_torque, rigid_arm
from jaxfdi.fusion import LEAN
from jaxfdi.identify import DEFAULT_SMOOTHING, minimize, window_samples
from jaxfdi.identify import rigid as R
from jaxfdi.identify import servo as S
from jaxfdi.identify.stats import take
from jaxfdi.sim.devices import cpu_name

BENCH = Path(__file__).resolve().parent
TAU, GAIN = np.array([0.062, 0.034, 0.036]), np.array([1.13, 1.32, 1.28])
TRUE_ARM = dict(
    masses=(3.3, 1.8, 1.1),
    com=(0.45, 0.42, 0.27),
    inertia=(0.27, 0.1, 0.033),
    armature=(0.22, 0.09, 0.055),
    viscous=(0.25, 0.08, 0.06),
    coulomb=(0.35, 0.17, 0.12),
)


def servo_problem(n: int, seconds: float) -> dict:
    """Training and validation data of the servo fit, float64, and its start."""
    sc = jaxfdi.sample_scenarios(n + 1, seed=11, tau=TAU, gain=GAIN, mismatch=0.0, encoder_noise=2e-4, faults=[[0, 0, 0]])
    _, traj = jaxfdi.simulate(sc, n_steps=int(seconds * 1000), record=True, dtype=jnp.float64, layout=LEAN)
    rec = data.pad_recordings(data.from_trajectory(traj, sc))
    train, val = S.servo_data(take(rec, range(n)), 250, jnp.float64), S.servo_data(take(rec, [n]), 250, jnp.float64)
    z0 = jnp.asarray(np.log(np.r_[jaxfdi.core.plant.DEFAULT_TAU, jaxfdi.core.plant.DEFAULT_GAIN]))
    train["scale"] = S.servo_loss(z0, train)
    return dict(train=train, val=val, z0=z0, loss=S.servo_loss, residuals=S.servo_residuals)


def servo_scores(z, problem) -> dict:
    tau, gain, offset = S.unpack(jnp.asarray(z), 3)
    v = problem["val"]
    rms = S.servo_rms(tau, gain, offset, v["y"], v["u"], v["weight"], 1e-3)
    err = np.max(np.abs(np.r_[np.asarray(tau) / TAU, np.asarray(gain) / GAIN] - 1))
    return dict(parameter_error=float(err), validation=float(np.sqrt(np.mean(np.asarray(rms) ** 2))))


def rigid_problem(n: int, steps: int = 2500) -> dict:
    """Torque recordings of the coupled arm (the true motors' torque at the true velocity)."""
    true = rigid_arm(**TRUE_ARM)
    sc = jaxfdi.sample_scenarios(n + 1, seed=5, plant="rigid", rigid=true, mismatch=0.0, encoder_noise=2e-4, faults=[[0, 0, 0]], duration_range=(0.8, 1.2))
    _, traj = jaxfdi.simulate(sc, n_steps=steps, record=True, dtype=jnp.float64, layout=LEAN)
    tau = np.asarray(motor_torque(true, np.gradient(np.asarray(traj.theta), 1e-3, axis=1), np.asarray(traj.u)))
    recs = [dataclasses.replace(r, tau=tau[i], u=None) for i, r in enumerate(data.from_trajectory(traj, sc))]
    rec = data.pad_recordings(recs)
    window = window_samples(DEFAULT_SMOOTHING, 1e-3, 3)
    train, val = (R.motion(take(rec, idx), "tau", window, 3, jnp.float64) for idx in (range(n), [n]))
    train["template"] = val["template"] = jax.tree_util.tree_map(jnp.asarray, rigid_arm())
    loss, residuals = R.loss_of(R.MECHANICS, False)
    return dict(train=train, val=val, z0=jnp.asarray(R.encode(rigid_arm(), R.MECHANICS)), loss=loss, residuals=residuals)


def rigid_scores(z, problem) -> dict:
    arm = R.decode(jnp.asarray(z), problem["val"]["template"], R.MECHANICS)
    return dict(validation=R.prediction_errors(arm, problem["val"], False)[2])


def gradient_fit(problem, budget: int, method: str = "lbfgs") -> tuple:
    """jaxfdi's gradient fit (``method``) at ``budget``: (x, evals, warm seconds)."""
    kw = dict(method=method, residuals=problem["residuals"])
    minimize(problem["loss"], problem["z0"], problem["train"], max_evals=min(budget, 40), **kw)  # compiled
    t0 = time.perf_counter()
    best = minimize(problem["loss"], problem["z0"], problem["train"], max_evals=budget, tol=1e-12, **kw)
    return best.x, best.evals, time.perf_counter() - t0


def cmaes_fit(problem, budget: int, sigma: float = 0.2) -> tuple:
    """CMA-ES at ``budget`` candidates: (best x, evals, seconds, trace of (seconds, best x))."""
    import cmaes

    loss = jax.jit(problem["loss"])
    float(loss(problem["z0"], problem["train"]))  # compiled
    opt = cmaes.CMA(mean=np.asarray(problem["z0"], np.float64), sigma=sigma, seed=0)
    best, best_x, evals, trace = np.inf, np.asarray(problem["z0"]), 0, []
    t0 = time.perf_counter()
    while evals + opt.population_size <= budget:
        told = []
        for _ in range(opt.population_size):
            x = opt.ask()
            v = float(loss(jnp.asarray(x), problem["train"]))
            told.append((x, v if np.isfinite(v) else 1e30))
            if v < best:
                best, best_x = v, x
        evals += len(told)
        opt.tell(told)
        trace.append((time.perf_counter() - t0, best_x))
    return best_x, evals, time.perf_counter() - t0, trace


def least_squares_fit(problem, budget: int) -> tuple:
    """``scipy.optimize.least_squares`` (trf) on the servo's window residuals in ``z``."""
    d, n = problem["train"], 3

    def residual(z):
        tau, gain, offset = S.unpack(z, n)
        return S.window_residuals(tau, gain, offset, d["y"], d["u"], d["weight"], d["dt"]).reshape(-1)

    fun, jac = jax.jit(residual), jax.jit(jax.jacfwd(residual))
    z0 = np.asarray(problem["z0"])
    fun(jnp.asarray(z0)).block_until_ready(), jac(jnp.asarray(z0)).block_until_ready()  # compiled
    count = dict(evals=0, best=np.inf, x=z0)

    class Spent(Exception):
        pass

    def f(z):
        if count["evals"] + 1 > budget:
            raise Spent
        count["evals"] += 1
        r = np.asarray(fun(jnp.asarray(z)))
        if r @ r < count["best"]:
            count["best"], count["x"] = r @ r, np.array(z)
        return r

    def j(z):
        if count["evals"] + len(z) > budget:
            raise Spent
        count["evals"] += len(z)  # forward mode: one tangent per parameter
        return np.asarray(jac(jnp.asarray(z)))

    t0 = time.perf_counter()
    try:
        scipy.optimize.least_squares(f, z0, jac=j, method="trf", xtol=1e-12, ftol=1e-12, gtol=1e-12)
    except Spent:
        pass
    return count["x"], count["evals"], time.perf_counter() - t0


def time_to(problem, scores, target: float, budget: int, method: str) -> float:
    """Warm wall clock of the shortest gradient run (``method``; budgets 4, 8, 16, ...) whose
    validation error is at most ``target``; inf if none up to ``budget``."""
    b = 4
    while b <= 2 * budget:
        x, _, seconds = gradient_fit(problem, b, method)
        if scores(x, problem)["validation"] <= target:
            return seconds
        b *= 2
    return float("inf")


def first_reaching(trace, problem, scores, target: float) -> float:
    """The time of a CMA-ES trace's first best point with validation error <= ``target``."""
    last = None
    for seconds, x in trace:
        if last is None or not np.array_equal(x, last):
            last = x
            if scores(x, problem)["validation"] <= target:
                return seconds
    return float("inf")


GRADIENT = {"lbfgs": "L-BFGS", "levenberg_marquardt": "Levenberg-Marquardt"}


def compare(name: str, problem, scores, least_squares: bool, factor: int = 10) -> dict:
    """Every method on one problem; the budget is what L-BFGS spends to converge. The target
    error is L-BFGS's converged validation error + 1 %: each method's time to it is the gradient
    fits' shortest run that reaches it, CMA-ES's (at ``factor`` x the budget) its trace's."""
    out = {}
    for method in GRADIENT:
        x, evals, seconds = gradient_fit(problem, 4000, method)
        out[method] = dict(scores(x, problem), evals=evals, seconds=seconds)
    budget = out["lbfgs"]["evals"]
    if least_squares:
        x, evals, seconds = least_squares_fit(problem, budget)
        out["least_squares"] = dict(scores(x, problem), evals=evals, seconds=seconds)
    for label, b in (("cmaes", budget), (f"cmaes_{factor}x", factor * budget)):
        x, evals, seconds, trace = cmaes_fit(problem, b)
        out[label] = dict(scores(x, problem), evals=evals, seconds=seconds)
    target = 1.01 * out["lbfgs"]["validation"]
    reach = first_reaching(trace, problem, scores, target)
    out["target_validation"], out[f"cmaes_{factor}x_seconds_to_target"], out["budget"] = target, reach, budget
    lines = []
    for method, label in GRADIENT.items():
        # the gradient fit to CMA-ES's error at the equal budget; both to the common target
        out[f"{method}_speedup_to_cmaes_error"] = out["cmaes"]["seconds"] / time_to(problem, scores, out["cmaes"]["validation"], 4000, method)
        out[f"{method}_seconds_to_target"] = time_to(problem, scores, target, 4000, method)
        out[f"cmaes_time_ratio_to_{method}"] = reach / out[f"{method}_seconds_to_target"]
        lines.append(f"  {name:5s} {label} reaches the validation error of CMA-ES at L-BFGS's budget {out[f'{method}_speedup_to_cmaes_error']:.3g}x faster")
        lines.append(
            f"  {name:5s} to the target (L-BFGS's validation + 1 %): {label} {out[f'{method}_seconds_to_target']:.3g} s, "
            f"CMA-ES with {factor}x the budget {reach:.3g} s: {out[f'cmaes_time_ratio_to_{method}']:.3g}x"
        )
    for label, r in out.items():
        if isinstance(r, dict):
            extra = f", parameters within {100 * r['parameter_error']:.3g} %" if "parameter_error" in r else ""
            print(f"  {name:5s} {label:19s} validation {r['validation']:.4g}{extra}; {r['evals']} evaluations, {r['seconds']:.3g} s", flush=True)
    print("\n".join(lines), flush=True)
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--recordings", type=int, default=6)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rigid-recordings", type=int, default=6)
    ap.add_argument("--cmaes-factor", type=int, default=10, help="CMA-ES's larger budget, in L-BFGS budgets (default 10)")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.quick:
        args.recordings, args.seconds, args.rigid_recordings, args.cmaes_factor = 2, 1.0, 2, 2
    jax.config.update("jax_enable_x64", True)
    jaxfdi.configure_cpu(1)  # the fits run on one core; the simulations that make the data too
    result = dict(cpu=cpu_name(), cores=os.cpu_count(), load_average=os.getloadavg(), quick=args.quick)
    print(f"{cpu_name()}, {os.cpu_count()} cores; one core, float64")
    result["servo"] = compare("servo", servo_problem(args.recordings, args.seconds), servo_scores, True, args.cmaes_factor)
    rigid = rigid_problem(args.rigid_recordings, 1200 if args.quick else 2500)
    result["rigid"] = compare("rigid", rigid, rigid_scores, False, args.cmaes_factor)
    result["load_average_after"] = os.getloadavg()
    path = args.out or BENCH / "results" / ("identify_quick.json" if args.quick else "identify.json")
    jaxfdi.io.save_json(path, result)
    print(f"written {path}")
    return result


if __name__ == "__main__":
    main()
