"""``jaxfdi.sweep.run_sweep``: a run equals direct simulation, sharded = single device, kill +
resume is bitwise, a stop and a full disk leave whole chunks and resume bitwise, process shares
then merge, and the summaries of real runs (the fault model of section 5 included)."""

import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import float_tolerance

import jaxfdi
from jaxfdi import io
from jaxfdi import sweep as sw
from jaxfdi.cli import main
from jaxfdi.viz import sweep_figures
from sweep.cases import SMALL_ODD, write

ROOT = Path(__file__).resolve().parents[2]


def subprocess_env(**extra):
    env = dict(os.environ)
    env.update(JAX_PLATFORMS="cpu", JAX_ENABLE_X64="1", PYTHONPATH=str(ROOT / "src"))
    env.pop("XLA_FLAGS", None)
    env.update(extra)
    return env


def cli(*args, **env):
    return subprocess.Popen(
        [sys.executable, "-m", "jaxfdi.cli", "sweep", *map(str, args), "--no-progress"],
        env=subprocess_env(**env),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """The reference: SMALL_ODD run in this process (one device), merged."""
    d = tmp_path_factory.mktemp("ref")
    cfg = write(d, SMALL_ODD)
    spec = sw.load_sweep(cfg)
    timing = sw.run_sweep(spec, d / "out")
    sw.merge(spec, d / "out", plot=sweep_figures)
    return spec, cfg, d / "out", timing


def load(out):
    with np.load(Path(out) / "results.npz") as z:
        return {k: z[k] for k in z.files}


def assert_bitwise(a, b):
    """Same program, same chunk shape, same machine (a resumed or merged sweep): bitwise."""
    assert sorted(a) == sorted(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
        assert a[k].dtype == b[k].dtype, k


def assert_columns_close(a, b):
    """Other shapes (padding, device count): events and integers equal, floats to rounding."""
    assert sorted(a) == sorted(b)
    for k in a:
        assert a[k].dtype == b[k].dtype, k
        if np.issubdtype(a[k].dtype, np.floating):
            tol = float_tolerance(a[k].dtype)
            finite = a[k][np.isfinite(a[k])]
            scale = float(np.max(np.abs(finite))) if finite.size else 1.0
            np.testing.assert_allclose(a[k], b[k], rtol=tol, atol=tol * max(scale, 1e-30), err_msg=k)
        else:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


# --- runs ----------------------------------------------------------------------------


def test_run_equals_direct_simulation_and_summaries(small_run):
    spec, _, out, timing = small_run
    res = load(out)
    assert timing["chunks_run"] == 3 and len(res["index"]) == 42
    np.testing.assert_array_equal(res["index"], np.arange(42))
    # the padded short last chunk gives what an unpadded direct simulation gives, to the
    # rounding of float32 (another batch shape: XLA may vectorise the sums differently)
    scen, params, _ = sw.chunk_scenarios(spec, 2)
    m = jaxfdi.simulate(scen, params=params, n_steps=spec.steps)
    direct = {k: np.asarray(v) for k, v in sw.metrics_columns(m).items()}
    assert_columns_close({k: res[k][32:] for k in direct}, direct)
    cells = io.load_csv(out / "cells.csv")
    npz = np.load(out / "cells.npz")
    for c in range(6):
        sel = res["cell"] == c
        det = res["detected"][sel].astype(bool)
        assert cells["n"][c] == sel.sum() == 7
        np.testing.assert_allclose(cells["delay_mean_ms"][c], 1e3 * res["detection_delay"][sel][det].astype(np.float64).mean(), rtol=1e-12)
        np.testing.assert_allclose(npz["false_alarm_rate"][c], res["false_alarm"][sel].mean())
        np.testing.assert_allclose(npz["delay_p95_ms"][c], np.percentile(1e3 * res["detection_delay"][sel][det], 95))
    assert set(cells["fault_label"]) == {"J2", "J1+J3"}
    assert np.nanmean(npz["detection_rate"]) > 0.5  # the faults are found
    csv = io.load_csv(out / "results.csv")
    np.testing.assert_array_equal(csv["detection_delay"].astype(np.float32), res["detection_delay"])  # 9 digits round-trip float32
    np.testing.assert_array_equal(csv["theta_goal_2"], res["theta_goal_2"])  # 17 digits round-trip float64
    assert (out / "small.png").stat().st_size > 10_000


def test_sharded_four_devices_equals_single_device(small_run, tmp_path):
    spec, cfg, ref, _ = small_run
    p = cli(cfg, "--out", tmp_path / "out4", "--no-plots", XLA_FLAGS="--xla_force_host_platform_device_count=4")
    log = p.communicate(timeout=120)[0]
    assert p.returncode == 0, log
    assert json.loads((tmp_path / "out4" / "timing" / "process_0.json").read_text())["n_devices"] == 4
    # 4 vs 16 rows per device: another program, so floats to rounding, events exactly
    assert_columns_close(load(tmp_path / "out4"), load(ref))


def test_sigkill_then_resume_is_bitwise_identical(small_run, tmp_path):
    spec, cfg, ref, _ = small_run
    out = tmp_path / "killed"
    p = cli(cfg, "--out", out, "--no-plots", JAXFDI_SWEEP_PAUSE="1.5")
    t0 = time.time()
    while not list((out / "chunks").glob("chunk_*.sha256")):  # a chunk is done with its checksum: kill in the pause after it
        assert p.poll() is None, p.communicate()[0]
        assert time.time() - t0 < 120
        time.sleep(0.05)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    done = sorted((out / "chunks").glob("chunk_*.npz"))
    assert 1 <= len(done) < spec.n_chunks  # killed mid-run
    assert not list((out / "chunks").glob(".*tmp"))  # no half-written chunk visible
    stamps = {f.name: f.stat().st_mtime_ns for f in done}
    # resuming without --resume is refused, and so is resuming another sweep
    other = write(tmp_path, SMALL_ODD.replace("seed = 7", "seed = 9"), "other.toml")
    assert main(["sweep", str(cfg), "--out", str(out)]) == 2
    assert main(["sweep", str(other), "--out", str(out), "--resume"]) == 2
    p = cli(cfg, "--out", out, "--resume", "--no-plots")
    log = p.communicate(timeout=120)[0]
    assert p.returncode == 0, log
    assert f"skipped {len(done)} finished chunks" in log
    assert {f.name: f.stat().st_mtime_ns for f in done} == stamps  # finished chunks untouched
    # bitwise against the same command run straight through (same program, chunk shape and
    # devices); the in-process reference has another device count: equal to rounding
    straight = cli(cfg, "--out", tmp_path / "straight")
    log = straight.communicate(timeout=120)[0]
    assert straight.returncode == 0, log
    assert_bitwise(load(out), load(tmp_path / "straight"))
    assert_columns_close(load(out), load(ref))


def test_process_shares_then_merge(small_run, tmp_path):
    spec, cfg, ref, _ = small_run
    out = tmp_path / "multi"
    sw.run_sweep(spec, out, process_id=0, num_processes=2)  # process 0 writes the manifest
    assert sorted(f.name for f in (out / "chunks").glob("*.npz")) == ["chunk_0000000.npz", "chunk_0000002.npz"]
    with pytest.raises(ValueError, match="1 of 3 chunks are missing"):
        sw.merge(spec, out)
    sw.run_sweep(spec, out, process_id=1, num_processes=2)
    assert main(["sweep", str(cfg), "--out", str(out), "--merge-only", "--no-plots", "--no-progress"]) == 0
    assert_bitwise(load(out), load(ref))
    assert jaxfdi.sim.devices.process_share(7, 2, 3) == [2, 5]
    with pytest.raises(ValueError, match="process_id must be in"):
        jaxfdi.sim.devices.process_share(7, 3, 3)


def test_delay_standard_errors_and_the_plot_bands(small_run, monkeypatch):
    from jaxfdi.viz import sweep as viz_sweep

    spec, _, out, _ = small_run
    res = sw.load_results(spec, out)
    cells = sw.summarize_cells(spec, res)
    for c in range(spec.n_cells):  # against numpy, cell by cell
        sel = (res["cell"] == c) & res["detected"].astype(bool)
        d = 1e3 * res["detection_delay"][sel].astype(np.float64)
        expected = np.std(d, ddof=1) / np.sqrt(d.size) if d.size > 1 else np.nan
        np.testing.assert_allclose(cells["delay_sem_ms"][c], expected, rtol=1e-9, atol=1e-12)
        excited = (res["cell"] == c) & res["faulty"].astype(bool) & ~res["undetectable"].astype(bool) & ~res["marginal"].astype(bool)
        assert cells["n_detectable"][c] == excited.sum()
    bands = {}
    save = viz_sweep.save_figure

    def spy(fig, path, **kw):
        bands[Path(path).name] = [len(ax.collections) for ax in fig.axes]
        return save(fig, path, **kw)

    monkeypatch.setattr(viz_sweep, "save_figure", spy)
    viz_sweep.plot_sweep(spec, cells, out)
    # two panels (delay, false-alarm rate), one band per fault group in each
    assert bands["small.png"] == [2, 2], bands


# --- the fault model of section 5 in sweeps -------------------------------------------

# J2 jammed or no actuator fault x the two readings of a partial fault; J2 starts 20 ms late
# and clears 0.15 s after its start, random incipient ramps; encoder 3 biased from the middle
# of the move; the gripper among the outputs: 4 cells x 3 samples in chunks of 8 and 4
FAULT_MODEL = """
[sweep]
seed = 11
samples = 3
steps = 400
chunk_size = 8
outputs = ["theta1", "theta2", "theta3", "gripper"]

[scenario]
fault = [[0, 0.6, 0], [0, 0, 0]]
mix = [0, 1]
duration = 0.3
move_start = 0.02
onset = 0.1
stagger = [0, 0.02, 0]
clear_after = [inf, 0.15, inf]
ramp = {low = 0.0, high = 0.02}
encoder_bias = [0, 0, 0.01]
sensor_onset_fraction = 0.5

[params]
window = 40
wait = 30
fit_margin = 10.0
gripper_threshold = 5e-3
"""


@pytest.fixture(scope="module")
def fault_model_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("fault_model")
    spec = sw.load_sweep(write(d, FAULT_MODEL))
    sw.run_sweep(spec, d / "out")
    sw.merge(spec, d / "out")
    return spec, d / "out"


def test_fault_model_factors_map_onto_make_scenarios(fault_model_run):
    spec, _ = fault_model_run
    assert (spec.n_cells, spec.n_chunks, spec.fdi_outputs) == (4, 2, ("theta1", "theta2", "theta3", "gripper"))
    scen, params, cols = sw.chunk_scenarios(spec, 0)
    d = params.diagnosis
    assert d.outputs == spec.fdi_outputs and (int(d.window), int(d.wait), float(d.fit_margin), float(d.gripper_threshold)) == (40, 30, 10.0, 5e-3)
    np.testing.assert_array_equal(scen.stagger, np.broadcast_to([0, 0.02, 0], scen.stagger.shape))
    np.testing.assert_array_equal(scen.clear, np.broadcast_to([np.inf, 0.1 + 0.02 + 0.15, np.inf], scen.clear.shape))  # after the joint's start
    np.testing.assert_array_equal(cols["clear_time_2"], scen.clear[:, 1])
    assert np.all((scen.ramp >= 0) & (scen.ramp <= 0.02)) and len(np.unique(scen.ramp)) == scen.ramp.size  # drawn per scenario and joint
    np.testing.assert_array_equal(scen.mix, cols["mix"] == 1)
    np.testing.assert_array_equal(scen.mix, cols["cell"] % 2 == 1)  # mix is the second grid axis
    np.testing.assert_array_equal(scen.sensor.bias, np.broadcast_to([0, 0, 0.01], scen.sensor.bias.shape))
    np.testing.assert_allclose(scen.sensor.onset, np.broadcast_to(0.02 + 0.3 * 0.5, scen.sensor.onset.shape), rtol=1e-15)
    np.testing.assert_array_equal(cols["sensor_onset_time"], scen.sensor.onset[:, 0])
    np.testing.assert_array_equal(scen.sensor.gripper_onset, np.inf)  # no gripper fault asked for
    assert not np.any(scen.sensor.stuck) and np.all(scen.sensor.drift == 0)


def test_fault_model_sweep_equals_direct_simulation(fault_model_run):
    spec, out = fault_model_run
    res = load(out)
    assert len(res["index"]) == 12
    for c in range(spec.n_chunks):  # chunk 1 is padded from 4 to 8 rows
        _, first, stop = sw.chunk_rows(spec, c)
        scen, params, _ = sw.chunk_scenarios(spec, c)
        m = jaxfdi.simulate(scen, params=params, n_steps=spec.steps)
        direct = {k: np.asarray(v) for k, v in sw.metrics_columns(m).items()}
        assert {"diagnosis", "diagnosis_time", "true_class", "diagnosis_correct", "gripper_peak", "k_hat_sticking_2"} <= set(direct)
        assert_columns_close({k: res[k][first:stop] for k in direct}, direct)
    names = jaxfdi.core.diagnosis.class_names(3)
    # J2 (partial, cleared) with a biased encoder 3 is a multiple fault; encoder 3 alone is E3
    np.testing.assert_array_equal(res["true_class"], np.where(res["cell"] < 2, names.index("multiple"), names.index("E3")))
    assert np.all(np.isfinite(res["gripper_peak"]))  # the gripper is used
    cells = np.load(out / "cells.npz")
    for c in range(spec.n_cells):  # the summaries against numpy, cell by cell
        sel = res["cell"] == c
        fault = sel & (res["true_class"] != 0)
        right = fault & res["diagnosis_correct"].astype(bool)
        np.testing.assert_allclose(cells["diagnosis_accuracy"][c], right.sum() / fault.sum())
        np.testing.assert_allclose(cells["ambiguous_rate"][c], (res["diagnosis"][sel] == names.index("ambiguous")).mean())
        expected = 1e3 * res["diagnosis_time"][right].astype(np.float64).mean() if right.any() else np.nan
        np.testing.assert_allclose(cells["diagnosis_time_mean_ms"][c], expected, rtol=1e-12)
    assert set(sw.SUMMARY_COLUMNS) <= set(cells.files)


def test_diagnosis_summaries_by_hand(fault_model_run):
    spec, out = fault_model_run
    res = dict(sw.load_results(spec, out))
    np.testing.assert_array_equal(res["cell"], np.arange(12) % 4)  # row i: cell i % 4, sample i // 4
    A2, E3, MULT, AMB = 2, 6, 8, 9
    res["true_class"] = np.array([A2, 0, MULT, E3] * 3)
    res["diagnosis"] = np.array([A2, 0, E3, E3, AMB, 0, E3, E3, A2, AMB, E3, 0])
    res["diagnosis_correct"] = res["diagnosis"] == res["true_class"]
    res["diagnosis_time"] = np.array([0.15, np.inf, 0.2, 0.1, 0.3, np.inf, 0.2, 0.3, 0.25, 0.3, 0.2, np.inf], np.float32)
    cells = sw.summarize_cells(spec, res)
    # cell 0: A2 right twice (150, 250 ms), once ambiguous; cell 1: fault-free, one ambiguous;
    # cell 2: multiple taken for E3 every time; cell 3: E3 right twice (100, 300 ms), once missed
    np.testing.assert_allclose(cells["diagnosis_accuracy"], [2 / 3, np.nan, 0.0, 2 / 3])
    np.testing.assert_allclose(cells["ambiguous_rate"], [1 / 3, 1 / 3, 0.0, 0.0])
    np.testing.assert_allclose(cells["diagnosis_time_mean_ms"], [200.0, np.nan, np.nan, 200.0], rtol=1e-6)


def test_a_full_disk_stops_the_sweep_naming_the_folder_and_it_resumes_once_space_is_back(small_run, tmp_path, monkeypatch, capsys):
    spec, cfg, ref, _ = small_run
    real = np.savez
    calls = []

    def savez(fh, **arrays):  # the second chunk file finds the disk full half-way through
        calls.append(1)
        if len(calls) == 2:
            fh.write(b"PK\x03\x04 half a chunk")
            raise OSError(errno.ENOSPC, "No space left on device")
        real(fh, **arrays)

    monkeypatch.setattr(np, "savez", savez)
    out = tmp_path / "full"
    with pytest.raises(OSError, match=r"No space left on device: cannot write chunk_0000001.npz") as info:
        sw.run_sweep(spec, out)
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(out / "chunks")
    assert sorted(p.name for p in (out / "chunks").iterdir()) == ["chunk_0000000.npz", "chunk_0000000.sha256"]  # no half-written file
    assert not sw.store.bad_chunks(spec, out, [0]) and not sw.store.lock_path(out, 0).exists()
    calls.clear()
    cli_out = tmp_path / "full_cli"
    assert main(["sweep", str(cfg), "--out", str(cli_out), "--no-plots", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(
        f"error: No space left on device: cannot write chunk_0000001.npz ({cli_out / 'chunks'}); the 1 finished chunks in {cli_out}/chunks are kept"
    )
    assert err.strip().endswith(f"free space, then jaxfdi sweep {cfg} --out {cli_out} --no-plots --no-progress --resume"), err
    monkeypatch.setattr(np, "savez", real)  # space is back
    t = sw.run_sweep(spec, out, resume=True)
    assert (t["chunks_skipped"], t["chunks_run"]) == (1, spec.n_chunks - 1)
    sw.merge(spec, out)
    assert main(["sweep", str(cfg), "--out", str(cli_out), "--no-plots", "--no-progress", "--resume"]) == 0
    for folder in (out, cli_out):  # the same program on the same chunks as the reference: bitwise
        assert_bitwise(load(folder), load(ref))


def test_a_stop_finishes_the_chunk_in_flight_and_starts_no_other(small_run, tmp_path):
    spec, _, ref, _ = small_run
    out = tmp_path / "stopped"
    done = []
    t = sw.run_sweep(spec, out, progress=lambda d, total, info: done.append(d), stop=lambda: len(done) >= 1)
    # chunk 1 was dispatched before chunk 0 was written (host work overlaps the devices): both written
    assert t["stopped"] and t["chunks_run"] == 2 and t["chunks_left"] == 1 and sw.missing_chunks(spec, out) == [2]
    leftover = out / "chunks" / ".chunk_0000002.npz.abc123.tmp"  # what a killed write leaves
    leftover.write_bytes(b"half")
    t = sw.run_sweep(spec, out, resume=True)
    assert not t["stopped"] and t["chunks_run"] == 1 and not leftover.exists()
    sw.merge(spec, out)
    assert_bitwise(load(out), load(ref))
