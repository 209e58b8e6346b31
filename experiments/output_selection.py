"""Which measured outputs the FDI structure needs: paper section 5 and fig. 6.

The paper measures the joint angles theta_1r..theta_3r and the gripper position X_g and picks
fault/output pairs by the sensitivity-matrix method. Here:

1. the sensitivity matrix of every residual to every fault parameter (actuator k_i, encoder
   bias, gripper bias) along the default move, by forward-mode autodiff, for each of the 15
   non-empty output sets; the signature matrices, and the set ``select_outputs`` picks for the
   single actuator and encoder faults;
2. one batch of single faults, all kinds (blocked and partial actuators under both readings,
   some clearing, some incipient; encoder bias, stuck and drift; gripper bias) with sensor
   noise and 5 % plant mismatch, and a batch of fault-free runs, diagnosed with the output
   sets {encoders} (fig. 2), {encoders + X_g} (fig. 6), {X_g}, {two encoders + X_g} and the
   chosen one: diagnosis accuracy over the detectable faults (those a noise-free run of the
   same scenario sees), the confusion matrix, mean / p95 time to diagnosis, the ambiguous
   rate, false alarms on fault-free runs.

The gripper threshold of each set is calibrated on 1000 separate fault-free runs (1.1 times the
largest level |r_g| stayed above for ``hold`` samples): on a joint whose encoder the set leaves
out the model's open-loop angle stands in, and its drift under the mismatch enters r_g.

    python experiments/output_selection.py [--per-class 300] [--fault-free 5000] [--quick]

Writes ``experiments/results/output_selection/`` (``results.json``, ``table.txt`` with the
confusion matrices, ``signatures.png``).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import jax
import numpy as np

import jaxfdi
from jaxfdi import report, sensitivity
from jaxfdi.batching import n_rows, take_rows
from jaxfdi.core.diagnosis import class_names, output_names
from jaxfdi.sim.devices import cpu_name
from jaxfdi.viz import save_figure, signature_figure

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "experiments" / "results" / "output_selection"
J = 3
NAMES = class_names(J)
ENCODERS = output_names(J)[:-1]
SETS = {
    "encoders (fig. 2)": ENCODERS,
    "encoders + X_g (fig. 6)": output_names(J),
    "X_g only": ("gripper",),
    "theta1, theta2 + X_g": ("theta1", "theta2", "gripper"),
}
STEPS = 3000


def single_faults(n_per_class: int, seed: int):
    """Every single-fault class: fault-free, A1..A3 blocked, A1..A3 partial (k = 0.6, sticking or
    mix), then E1..E3 (bias, stuck or drift) and G; 20 % of the actuator faults clear, 30 % are
    incipient."""
    rows = np.concatenate([np.zeros((1, J)), np.eye(J), 0.6 * np.eye(J)])
    n = (len(rows) + J + 1) * n_per_class
    return jaxfdi.sample_scenarios(n, seed=seed, faults=rows, sensor_faults=True, partial="both", clear_fraction=0.2, incipient_fraction=0.3)


def noise_free(scen):
    return dataclasses.replace(scen, encoder_noise=0 * scen.encoder_noise, gripper_noise=0 * scen.gripper_noise)


def calibrated(outputs, calib):
    """Params for an output set, the gripper threshold calibrated on fault-free runs: 1.1 times
    the largest level |r_g| stayed above for ``hold`` samples in a row (the alarm rule's own
    statistic), so none of these runs would alarm."""
    params = jaxfdi.default_params(outputs=outputs)
    if "gripper" not in outputs:
        return params, None
    hold = int(params.detector.hold)
    peak = 0.0
    for first in range(0, n_rows(calib), 250):
        chunk = take_rows(calib, slice(first, first + 250))
        _, traj = jaxfdi.simulate(chunk, params=params, n_steps=STEPS, record=True)
        r = np.linalg.norm(np.asarray(traj.gripper_residual), axis=-1)
        window_min = np.min(np.stack([r[:, i : r.shape[1] - hold + 1 + i] for i in range(hold)]), axis=0)
        peak = max(peak, float(window_min.max()))
    h = 1.1 * peak
    return jaxfdi.default_params(outputs=outputs, gripper_threshold=h), h


def evaluate(name, outputs, faulty, free, calib):
    start = time.perf_counter()
    params, h_g = calibrated(outputs, calib)
    m = jax.device_get(jaxfdi.simulate(faulty, params=params, n_steps=STEPS))
    clean = jax.device_get(jaxfdi.simulate(noise_free(faulty), params=params, n_steps=STEPS))
    fm = jax.device_get(jaxfdi.simulate(free, params=params, n_steps=STEPS))
    truth, diag = np.asarray(m.true_class), np.asarray(m.diagnosis)
    single = (truth > 0) & (truth <= 2 * J + 1)
    detectable = single & (np.asarray(clean.diagnosis) != 0)
    correct = np.asarray(m.diagnosis_correct)
    delay = (np.asarray(m.diagnosis_time) - np.asarray(faulty.onset)) * 1e3
    ok = detectable & correct
    free_alarm = np.asarray(fm.alarm).any(-1) | (np.asarray(fm.diagnosis) != 0)
    per_class = {}
    for c in range(1, 2 * J + 2):
        rows = detectable & (truth == c)
        per_class[NAMES[c]] = dict(n=int(rows.sum()), accuracy=float(correct[rows].mean()) if rows.any() else float("nan"))
    row = dict(
        set=name,
        outputs=list(outputs),
        gripper_threshold_m=h_g,
        n_single=int(single.sum()),
        n_detectable=int(detectable.sum()),
        accuracy=float(correct[detectable].mean()),
        accuracy_all_single=float(correct[single].mean()),
        ambiguous_rate=float(np.mean(diag[detectable] == NAMES.index("ambiguous"))),
        wrong_rate=float(np.mean(~correct[detectable] & (diag[detectable] != NAMES.index("ambiguous")) & (diag[detectable] != 0))),
        delay_mean_ms=float(np.mean(delay[ok])) if ok.any() else float("nan"),
        delay_p95_ms=float(np.percentile(delay[ok], 95)) if ok.any() else float("nan"),
        fault_free_runs=int(len(free_alarm)),
        false_alarms=int(free_alarm.sum()),
        per_class=per_class,
        seconds=time.perf_counter() - start,
    )
    return row, report.format_confusion(m, J)


def signatures(quick: bool):
    """The sensitivity analysis: every output set's signature, and the chosen set."""
    sens = sensitivity.output_sensitivities(n_steps=1500)
    faults = sensitivity.fault_names(J)
    chosen = sensitivity.select_outputs(faults[: 2 * J], sensitivities=sens)
    panels = []
    shown = dict(SETS) if tuple(chosen.outputs) in SETS.values() else dict(SETS) | {"chosen": chosen.outputs}
    for title, outputs in shown.items():
        s = sens[tuple(outputs)]
        title = title + (", chosen by select_outputs" if tuple(outputs) == tuple(chosen.outputs) else "")
        panels.append(
            dict(
                normalised=sensitivity.normalised_signature(s),
                signature=sensitivity.signature_matrix(s),
                residual_names=s.residual_names,
                fault_names=s.fault_names,
                title=title,
            )
        )
    table = {
        "+".join(c.outputs): dict(
            isolates=c.isolates, angle_deg=float(np.degrees(c.angle)), ambiguous=[list(p) for p in c.ambiguous], undetectable=c.undetectable
        )
        for c in chosen.candidates
    }
    return chosen, panels, table


def mm(value) -> str:
    return "-" if value is None else f"{1e3 * value:.1f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--per-class", type=int, default=300, help="scenarios per fault class")
    ap.add_argument("--fault-free", type=int, default=5000, help="fault-free runs for the false-alarm rate")
    ap.add_argument("--quick", action="store_true", help="a small run (30 per class, 1000 fault-free)")
    args = ap.parse_args()
    if args.quick:
        args.per_class, args.fault_free = 30, 1000
    jax.config.update("jax_enable_x64", True)  # the sensitivities are float64; simulate stays float32
    OUT.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    chosen, panels, candidates = signatures(args.quick)
    save_figure(signature_figure(panels), OUT / "signatures.png")
    sets = dict(SETS)
    sets["chosen by select_outputs"] = chosen.outputs
    faulty = single_faults(args.per_class, seed=11)
    free = jaxfdi.sample_scenarios(args.fault_free, seed=12, faults=np.zeros((1, J)))
    calib = jaxfdi.sample_scenarios(1000, seed=13, faults=np.zeros((1, J)))
    rows, text = [], []
    for name, outputs in sets.items():
        row, confusion = evaluate(name, outputs, faulty, free, calib)
        rows.append(row)
        text.append(f"## {name}: {'+'.join(outputs)}\n\n{confusion}\n")
        print(
            f"{name:28s} accuracy {row['accuracy']:6.1%}  ambiguous {row['ambiguous_rate']:6.1%}  wrong {row['wrong_rate']:6.1%}  "
            f"delay {row['delay_mean_ms']:6.1f} / p95 {row['delay_p95_ms']:6.1f} ms  false alarms {row['false_alarms']}/{row['fault_free_runs']}"
        )
    head = "| output set | detectable | accuracy | ambiguous | wrong (incl. multiple) | mean delay ms | p95 ms | false alarms | h_g mm |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|\n"
    table = head + "".join(
        f"| {r['set']} | {r['n_detectable']}/{r['n_single']} | {r['accuracy']:.1%} | {r['ambiguous_rate']:.1%} | {round(r['wrong_rate'] * r['n_detectable'])} | "
        f"{r['delay_mean_ms']:.1f} | {r['delay_p95_ms']:.1f} | {r['false_alarms']}/{r['fault_free_runs']} | "
        f"{mm(r['gripper_threshold_m'])} |\n"
        for r in rows
    )
    jaxfdi.io.save_text(OUT / "table.txt", table + "\n" + "\n".join(text))
    jaxfdi.io.save_json(
        OUT / "results.json",
        dict(
            cpu=cpu_name(),
            per_class=args.per_class,
            steps=STEPS,
            chosen=list(chosen.outputs),
            chosen_pairs=[list(p) for p in chosen.pairs],
            candidates=candidates,
            rows=rows,
            seconds=time.perf_counter() - t0,
        ),
    )
    print(table)
    print(f"wrote {OUT} in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
