"""How the default FDI parameters of ``jaxfdi.default_params`` were chosen (reproducible).

    python experiments/default_params.py [--runs 65536]

* ``K_R``, ``K_I``: the gradient-tuned gains of the gain-tuning experiment (the observer loop
  inside the plant's PI-loop bound on every joint: asymptotically stable and faster than the
  plant, the paper's two rules, section 2).
* ``a = 0.15``: with a relative plant/model mismatch ``delta`` (5 % on gain and time
  constant) a healthy joint's corrective control is ``x_c1 ~ (dK/K - dtau/tau) u``, at most
  ``0.1 |u|``; 0.15 leaves half of that again for the observer's transients. Measured
  (``results/defaults/defaults.json``): the calibrated thresholds with ``a = 0.15`` sit at the
  noise floor (larger ``a`` lowers them no further) while ``a = 0`` needs 3.6x higher ones.
* ``h``: the empirical ``1 - alpha_j`` quantile of the fault-free window peaks over
  ``--runs`` runs (``tuning.calibrate_thresholds``, ``alpha = 2.5e-4`` per run), whose moves
  include the supervisor's re-plan speeds (``tuning.fault_free_runs``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import jaxfdi

OUT = Path(__file__).resolve().parent / "results" / "defaults"
K_R = (237.4, 199.4, 161.0)
K_I = (1366.4, 1159.8, 945.3)
EFFORT_GAINS = (0.0, 0.1, 0.15, 0.2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=65536)
    ap.add_argument("--out", type=Path, default=OUT)
    a = ap.parse_args()
    jaxfdi.configure_cpu()
    from jaxfdi import io, tuning

    rows = {}
    for gain in EFFORT_GAINS:
        p = jaxfdi.default_params(k_r=K_R, k_i=K_I, effort_gain=gain)
        cal = tuning.calibrate_thresholds(p, n_runs=a.runs, seed=2026)
        rows[gain] = np.asarray(cal["threshold"], np.float64)
        print(f"a = {gain:.2f}: h = {np.round(rows[gain], 4).tolist()} V ({cal['seconds']:.1f} s)")
    chosen = jaxfdi.default_params(k_r=K_R, k_i=K_I, effort_gain=0.15, threshold=rows[0.15])
    rho = np.asarray(jaxfdi.spectral_radius(chosen.observer, chosen.dt))
    bound = tuning.default_radius(chosen)
    print(f"observer loop spectral radius {np.round(rho, 5).tolist()} < plant PI loop {np.round(bound, 5).tolist()}: {bool(np.all(rho < bound))}")
    a.out.mkdir(parents=True, exist_ok=True)
    io.save_json(
        a.out / "defaults.json",
        dict(
            k_r=K_R,
            k_i=K_I,
            runs=a.runs,
            thresholds_by_effort_gain={f"{g:g}": h.tolist() for g, h in rows.items()},
            spectral_radius=rho.tolist(),
            plant_pi_radius=np.asarray(bound).tolist(),
        ),
    )
    print(json.dumps({f"{g:g}": np.round(h, 4).tolist() for g, h in rows.items()}))


if __name__ == "__main__":
    main()
