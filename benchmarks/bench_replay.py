"""Offline FDI speed: ``jaxfdi.data.replay`` on a folder's worth of recordings, in recordings/s.

    python benchmarks/bench_replay.py [--recordings 1000] [--seconds 10] [--quick] [--out FILE]

The recordings: ``--recordings`` runs of ``--seconds`` s at 1 kHz, 3 joints, each generator on
the plant it watches (the paper's observer on the servos, the torque residual on the coupled
rigid arm: ``generator="torque"``, ``plant="rigid"``). Replay's cost does not depend on what
the samples hold, so 100 distinct simulated runs (``record=True``, encoder noise 2e-4 rad) are
tiled to the count. Measured side by side in one process, every program compiled first, best
of 3:

- ``replay``: the padded batch through the generator and the detector sample by sample
  (float32, the default), split over the devices (one per core); recordings/s and samples/s;
  its first call (compilation included); and the same program on one device
  (``replay_arrays`` on unsharded arrays: replay before it split the batch), with the ratio;
- ``simulate`` of the same number of runs and samples (the plant, controller and the same FDI
  structure, no recording): what a replay costs against simulating the runs;
- loading: ``load_recordings`` of 100 of the runs written as CSV files (parsing, the time grid,
  padding), in recordings/s.

Writes ``benchmarks/results/replay.json`` (``--out`` elsewhere); ``--quick``: 8 recordings of
0.5 s (the test suite's check that the path runs; its numbers mean nothing).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DISTINCT = 100  # simulated runs, tiled to the requested count


def best_of(fn, repeats: int = 3) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def measure(generator: str, plant: str, n_rec: int, n_steps: int) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    import jaxfdi
    from jaxfdi import data, io
    from jaxfdi.sim.run import cast_floats

    params = jaxfdi.default_params(generator=generator)
    distinct = min(DISTINCT, n_rec)
    sc = jaxfdi.sample_scenarios(distinct, seed=5, plant=plant, encoder_noise=2e-4)
    _, traj = jaxfdi.simulate(sc, params=params, n_steps=n_steps, record=True)
    recs = data.from_trajectory(traj, sc)
    batch = data.pad_recordings([recs[i % distinct] for i in range(n_rec)])
    t0 = time.perf_counter()
    jax.block_until_ready(data.replay(batch, params).alarm_time)
    first = time.perf_counter() - t0
    replay_s = best_of(lambda: jax.block_until_ready(data.replay(batch, params).alarm_time))
    # the same program on one device (what replay did before it split the batch): replay_arrays on unsharded arrays
    one = (np.asarray(batch.y, np.float32), np.asarray(batch.u, np.float32), np.asarray(batch.mask), np.asarray(batch.y[:, 0], np.float32))
    p32 = cast_floats(params, jnp.float32)
    jax.block_until_ready(data.replay_arrays(p32, *one).alarm_time)
    one_device_s = best_of(lambda: jax.block_until_ready(data.replay_arrays(p32, *one).alarm_time))
    tiled = jax.tree_util.tree_map(lambda a: np.asarray(a)[np.arange(n_rec) % distinct] if np.ndim(a) and np.shape(a)[0] == distinct else a, sc)
    jax.block_until_ready(jaxfdi.simulate(tiled, params=params, n_steps=n_steps).alarm_time)
    simulate_s = best_of(lambda: jax.block_until_ready(jaxfdi.simulate(tiled, params=params, n_steps=n_steps).alarm_time))
    with tempfile.TemporaryDirectory() as folder:
        for i, rec in enumerate(recs):
            io.save_csv(Path(folder) / f"run{i:03d}.csv", data.recording_columns(rec))
        load_s = best_of(lambda: data.load_recordings(folder, dt=float(params.dt)), repeats=1)
    samples = n_rec * n_steps
    return dict(
        generator=generator,
        plant=plant,
        replay_s=replay_s,
        replay_first_call_s=first,
        recordings_per_s=n_rec / replay_s,
        devices=len(jax.local_devices()),
        one_device_s=one_device_s,
        one_device_recordings_per_s=n_rec / one_device_s,
        speedup_vs_one_device=one_device_s / replay_s,
        samples_per_s=samples / replay_s,
        simulate_s=simulate_s,
        replay_vs_simulate=simulate_s / replay_s,
        csv_files_loaded=distinct,
        csv_load_s=load_s,
        csv_recordings_per_s=distinct / load_s,
    )


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recordings", type=int, default=1000)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--quick", action="store_true", help="8 recordings of 0.5 s (a check that the path runs)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "replay.json")
    args = ap.parse_args(argv)
    from jaxfdi import configure_cpu

    configure_cpu()
    from jaxfdi.sim.devices import cpu_name

    n_rec, seconds = (8, 0.5) if args.quick else (args.recordings, args.seconds)
    n_steps = int(round(seconds * 1000))
    result = dict(cpu=cpu_name(), cores=os.cpu_count(), load_average=os.getloadavg(), quick=args.quick, recordings=n_rec, seconds=seconds)
    print(f"{cpu_name()}, {os.cpu_count()} cores; {n_rec} recordings of {seconds:g} s at 1 kHz")
    result["runs"] = [measure("observer", "servo", n_rec, n_steps), measure("torque", "rigid", n_rec, n_steps)]
    for r in result["runs"]:
        print(
            f"{r['generator']:8s} ({r['plant']}): replay {r['replay_s']:.3f} s = {r['recordings_per_s']:.0f} recordings/s "
            f"({r['samples_per_s']:.3g} samples/s; first call {r['replay_first_call_s']:.1f} s; on one of the {r['devices']} devices "
            f"{r['one_device_recordings_per_s']:.0f} recordings/s, {r['speedup_vs_one_device']:.2f}x), simulate {r['simulate_s']:.3f} s "
            f"({r['replay_vs_simulate']:.2f}x the replay's time); CSV load {r['csv_recordings_per_s']:.0f} recordings/s"
        )
    result["load_average_after"] = os.getloadavg()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
