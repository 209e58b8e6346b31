"""The diagnosis steers the supervisor: a mixed-fault batch with the supervisor on.

Runs ``jaxfdi.sim.scenarios.mixed_faults`` (a permanent block, an encoder bias of 0.02 rad,
a gripper bias of 1-3 cm, a jam clearing 0.3 s after it starts, a staggered double block and
fault-free runs; the sampler's moves, onsets during the moves, 5 % plant mismatch, encoder
noise 2e-4 rad and gripper noise 1 mm) twice: with the gripper among the outputs (fig. 6: the
supervisor acts on the diagnosis) and with the encoders alone (fig. 2: every alarm is
ambiguous, and the default policy locks the alarmed joint, as every alarm was treated before
the diagnosis steered the supervisor). Prints and writes both tables (``report.outcome_by_kind``)
and a figure of tip paths under an encoder fault, before and after.

With ``--plant rigid`` the batch runs on the coupled rigid arm (5 % mismatch of its masses,
inertias, friction and motors) with its torque residual (``generator="torque"``).

    python experiments/closed_loop.py [--per-kind 256] [--seed 7] [--plant servo|rigid] [--out experiments/results/closed_loop]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import numpy as np

import jaxfdi
from jaxfdi import report
from jaxfdi.sim.scenarios import first_fault_time, mixed_faults
from jaxfdi.viz.demo import plot_tip_comparison

OUTPUTS = ("theta1", "theta2", "theta3", "gripper")


def tables(per_kind: int, seed: int, plant: str = "servo", n_steps: int = 3000):
    """Both runs of the batch: ``(scenarios, kinds, {"gripper": rows, "encoders": rows})``."""
    sc, kinds = mixed_faults(per_kind, seed=seed, plant=plant)
    onset = first_fault_time(sc)
    generator = "torque" if plant == "rigid" else "observer"
    out = {}
    for name, params in (("gripper", jaxfdi.default_params(outputs=OUTPUTS, generator=generator)), ("encoders", jaxfdi.default_params(generator=generator))):
        m = jaxfdi.simulate(sc, params=params, n_steps=n_steps, supervisor=True)
        out[name] = report.outcome_by_kind(m, kinds, onset)
    return sc, kinds, out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--per-kind", type=int, default=256, help="runs per fault kind (default 256)")
    ap.add_argument("--seed", type=int, default=7, help="seed of the batch (default 7)")
    ap.add_argument("--plant", choices=("servo", "rigid"), default="servo", help="the decoupled servos (default) or the coupled rigid arm")
    ap.add_argument("--out", type=Path, default=None, help="default experiments/results/closed_loop, or closed_loop_rigid")
    args = ap.parse_args(argv)
    args.out = args.out or Path("experiments/results/closed_loop" + ("_rigid" if args.plant == "rigid" else ""))
    args.out.mkdir(parents=True, exist_ok=True)
    sc, kinds, out = tables(args.per_kind, args.seed, args.plant)
    text = []
    for name, title in (
        ("gripper", "gripper among the outputs (fig. 6): the diagnosis steers the supervisor"),
        ("encoders", "encoders alone (fig. 2): every alarm ambiguous, the alarmed joint locked"),
    ):
        text += [f"{title}; {args.plant} plant, {args.per_kind} runs per kind, seed {args.seed}", report.format_table(out[name], report.KIND_COLUMNS), ""]
    print("\n".join(text))
    (args.out / "table.txt").write_text("\n".join(text))
    (args.out / "table.json").write_text(json.dumps(dict(plant=args.plant, per_kind=args.per_kind, seed=args.seed, **out), indent=1))
    if args.plant == "rigid":
        return
    # three encoder faults, one per joint: the tip paths with both outputs
    rows = np.flatnonzero(kinds == "encoder")[:3]
    few = jax.tree_util.tree_map(lambda x: np.asarray(x)[rows], sc)
    runs = [
        jaxfdi.simulate(few, params=p, n_steps=3000, supervisor=True, record=True)[1] for p in (jaxfdi.default_params(), jaxfdi.default_params(outputs=OUTPUTS))
    ]
    targets = np.asarray(jaxfdi.forward_kinematics(jaxfdi.Arm(), few.theta_goal))
    bias = np.asarray(few.sensor.bias)
    err = [np.linalg.norm(np.asarray(r.tip)[:, -1] - targets, axis=-1) * 1e3 for r in runs]
    titles = [
        f"encoder {j + 1} bias {bias[i, j]:+.2f} rad\nfinal error {err[0][i]:.1f} mm locked, {err[1][i]:.2f} mm virtual encoder"
        for i, j in enumerate(np.argmax(bias != 0, -1))
    ]
    path = plot_tip_comparison(*runs, targets, titles, args.out / "encoder_tip_paths.png", labels=("x_c1 alone: joint locked", "diagnosis: virtual encoder"))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
