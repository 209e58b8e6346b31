"""Sweeps: config validation, deterministic chunks, sharded = single device, kill + resume,
process shares, summaries, exact fault-zone areas."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest
from helpers import float_tolerance

import jaxfdi
from jaxfdi import io
from jaxfdi import sweep as sw
from jaxfdi.cli import main
from jaxfdi.viz import sweep_figures

ROOT = Path(__file__).resolve().parents[1]

# 2 fault matrices x 3 onsets x 8 samples = 48 scenarios in 3 chunks of 16 (last one full
# here; SMALL_ODD below has a short last chunk)
SMALL = """
[sweep]
name = "small"
seed = 7
samples = 8
steps = 700
chunk_size = 16

[scenario]
fault = [[0, 1, 0], [1, 0, 1]]
duration = {low = 0.3, high = 0.5}
move_start = 0.05
onset = [0.1, 0.2, 0.3]
mismatch = {low = 0.0, high = 0.1}
encoder_noise = 3e-4

[[plot]]
x = "onset"
group = "fault"
y = ["delay_mean_ms", "false_alarm_rate"]
file = "small.png"
"""
SMALL_ODD = SMALL.replace("samples = 8", "samples = 7")  # 42 scenarios: chunks of 16, 16, 10


def write(tmp_path, text, name="cfg.toml"):
    p = Path(tmp_path) / name
    p.write_text(text)
    return p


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


# --- config ------------------------------------------------------------------------


BAD = [
    ("[sweep]\nsamples = 4\n[scenaro]\nonset = 0.2\n", "unknown key 'scenaro'"),
    ("[scenario]\nonsett = 0.2\n", "unknown key 'scenario.onsett'"),
    ("[sweep]\nsampels = 3\n", "unknown key 'sweep.sampels'"),
    ("[scenario]\nonset = [-0.1, 0.2]\n", "scenario.onset = -0.1 is outside its allowed range [0, inf] s"),
    ("[scenario]\nmismatch = {low = 0.2, high = 0.1}\n", "scenario.mismatch: impossible range"),
    ("[scenario]\nmismatch = 1.5\n", "scenario.mismatch = 1.5 is outside its allowed range [0, 0.9]"),
    ("[scenario]\nencoder_noise = {start = 1e-4, stop = 0, num = 3, log = true}\n", "log grid needs start > 0"),
    ("[scenario]\ntheta_start = [0.1, 2.0, 0.1]\n", "joint 2 angle 2 rad is outside its limits [0, 1.5708]"),
    ("[scenario]\nfault = [0, 1, 0]\nblocking_angle = [0.2, 1.8]\n", "scenario.blocking_angle = 1.8 is outside its allowed range [0, 1.5708]"),
    ("[scenario]\nfault = [0, 0, 0]\nblocking_angle = 0.3\n", "needs a fault with some k > 0"),
    ("[scenario]\nonset = 0.3\nblocking_angle = 0.3\n", "give only one of onset, onset_fraction, blocking_angle"),
    ("[scenario]\ntarget_x = 1.0\n", "target_x and scenario.target_y must be given together"),
    ("[scenario]\nfault = [0.5, 2, 0]\n", "scenario.fault = 2 is outside its allowed range [0, 1]"),
    ("[scenario]\nduration = {low = 0, high = 1}\n", "scenario.duration = 0 is outside its allowed range (0, inf) s"),
    ("[scenario]\nmin_move = [0.1, 0.2]\n", "scenario.min_move can only be fixed"),
    ("[params]\nthreshold = {low = 0.1, high = 0.5}\n", "params.threshold: params are shared"),
    ("[params]\nthreshold = {values = [0.5, 0.0]}\n", "params.threshold = 0 is outside its allowed range (0, inf) V"),
    ("[params]\nhold = [2, 3.5]\n", "params.hold must be an integer"),
    ("[sweep]\nchunk_size = 0\n", "sweep.chunk_size (scenarios per chunk) must be a positive integer"),
    ("[sweep]\ndtype = 'float16'\n", "sweep.dtype must be 'float32' or 'float64'"),
    ("[scenario]\nonset = [0.2, 0.4]\n[[plot]]\nx = 'mismatch'\n", "plot[0].x = 'mismatch' is not a grid factor"),
    ("[scenario]\nonset = [0.2, 0.4]\n[[plot]]\nx = 'onset'\ny = 'delay'\n", "plot[0].y = 'delay' is not a summary column"),
    ("[supervisor]\nperiod = 0\n", "supervisor.period must be an integer >= 1"),
    ("[supervisor]\nspeeed = 1\n", "unknown key 'supervisor.speeed'"),
    ("[sweep]\nkind = 'zone_area'\n[zone_area]\njoints = [4]\n", "zone_area.joints must be a list of joint numbers in [1, 3]"),
    ("[sweep]\nkind = 'reach_map'\n[reach_map]\nangle = 3.0\n", "reach_map.angle = 3 is outside its allowed range [0, 1.5708]"),
    # the fault model of section 5
    ("[scenario]\nstagger = [0, -0.1, 0]\n", "scenario.stagger = -0.1 is outside its allowed range [0, inf) s"),
    ("[scenario]\nclear_after = 0\n", "scenario.clear_after = 0 is outside its allowed range (0, inf] s"),
    ("[scenario]\nramp = nan\n", "scenario.ramp = nan is outside its allowed range [0, inf) s"),
    ("[scenario]\nencoder_bias = [0, nan, 0]\n", "scenario.encoder_bias = nan is outside its allowed range"),
    ("[scenario]\nclear_after = {low = 0.1, high = inf}\n", "scenario.clear_after: a random range needs finite low and high"),
    ("[scenario]\nmix = 0.5\n", "scenario.mix must be 0 or 1"),
    ("[scenario]\nmix = {low = 0, high = 1}\n", "scenario.mix is a 0/1 switch"),
    ("[scenario]\nencoder_stuck = [0, 2, 0]\n", "scenario.encoder_stuck = 2 is outside its allowed range [0, 1]"),
    ("[scenario]\nencoder_bias = 0.01\nsensor_onset = 0.2\nsensor_onset_fraction = 0.5\n", "give only one of sensor_onset, sensor_onset_fraction"),
    ("[scenario]\nsensor_onset = 0.2\n", "scenario.sensor_onset times the sensor faults"),
    ("[scenario]\ngripper_bias_y = 0.01\nsensor_onset = -1\n", "scenario.sensor_onset = -1 is outside its allowed range [0, inf] s"),
    ("[params]\nwindow = 1\n", "params.window = 1 is outside its allowed range [2, inf) samples"),
    ("[params]\nwait = [0, 2.5]\n", "params.wait must be an integer"),
    ("[params]\nfit_margin = 0\n", "params.fit_margin = 0 is outside its allowed range (0, inf)"),
    ("[params]\ngripper_threshold = nan\n", "params.gripper_threshold = nan is outside its allowed range (0, inf) m"),
    ("[sweep]\noutputs = ['theta1', 'camera']\n", "sweep.outputs: unknown output 'camera'"),
    ("[sweep]\noutputs = 'theta1, gripper, x'\n", "sweep.outputs: unknown output 'x'"),
    ("[sweep]\noutputs = []\n", "sweep.outputs must name at least one of"),
    ("[sweep]\noutputs = 3\n", "sweep.outputs must be a list of output names"),
]


@pytest.mark.parametrize("text, message", BAD, ids=[m[:30] for _, m in BAD])
def test_bad_configs_name_the_key(tmp_path, text, message):
    with pytest.raises(ValueError) as exc:
        sw.load_sweep(write(tmp_path, text))
    assert message in str(exc.value)


def test_cli_rejects_before_running(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["sweep", str(write(tmp_path, BAD[1][0])), "--out", str(out)]) == 2
    assert "error: unknown key 'scenario.onsett'" in capsys.readouterr().err
    assert not out.exists()  # nothing ran, nothing written
    assert main(["sweep", str(tmp_path / "missing.toml")]) == 2


def test_expansion_and_dry_run(tmp_path, capsys):
    spec = sw.load_sweep(write(tmp_path, SMALL_ODD))
    assert (spec.n_cells, spec.n_scenarios, spec.n_chunks) == (6, 42, 3)
    assert [sw.chunk_rows(spec, c) for c in range(3)] == [(0, 0, 16), (0, 16, 32), (0, 32, 42)]
    assert main(["sweep", str(write(tmp_path, SMALL_ODD)), "--dry-run"]) == 0
    assert "6 cells x 7 samples = 42 scenarios x 700 steps; 3 chunks of 16" in capsys.readouterr().out
    # params grids multiply the cells; each params cell gets its own chunks
    spec2 = sw.load_sweep(write(tmp_path, SMALL_ODD + "[params]\nthreshold = {values = [0.5, 0.7]}\nhold = [3, 5, 8]\n"))
    assert (spec2.n_param_cells, spec2.n_cells, spec2.n_chunks) == (6, 36, 18)
    p = sw.cell_params(spec2, 5)  # last params cell: threshold 0.7, hold 8 (C order)
    np.testing.assert_array_equal(p.detector.threshold, [0.7, 0.7, 0.7])
    assert int(p.detector.hold) == 8


def test_chunks_are_deterministic_and_cells_get_their_grid_values(tmp_path):
    spec = sw.load_sweep(write(tmp_path, SMALL_ODD))
    s1, _, c1 = sw.chunk_scenarios(spec, 2)
    sw.chunk_scenarios(spec, 0)  # another chunk in between changes nothing
    s2, _, c2 = sw.chunk_scenarios(spec, 2)
    for a, b in zip(jax.tree_util.tree_leaves(s1), jax.tree_util.tree_leaves(s2)):
        np.testing.assert_array_equal(a, b)
    assert c1.keys() == c2.keys() and all(np.array_equal(c1[k], c2[k]) for k in c1)
    # cell = scenario index mod 6; fault axis first, onset second (C order)
    np.testing.assert_array_equal(c1["cell"], np.arange(32, 42) % 6)
    onsets = np.array([0.1, 0.2, 0.3])
    np.testing.assert_array_equal(s1.onset, onsets[c1["cell"] % 3])
    np.testing.assert_array_equal(s1.fault, np.array([[0, 1, 0], [1, 0, 1.0]])[c1["cell"] // 3])
    assert np.all((s1.move_duration >= 0.3) & (s1.move_duration <= 0.5))
    assert np.all(np.abs(s1.theta_goal - s1.theta_start) >= 0.2 - 1e-12)  # min_move default
    # a different seed gives different scenarios
    other = sw.load_sweep(write(tmp_path, SMALL_ODD.replace("seed = 7", "seed = 8"), "b.toml"))
    assert not np.array_equal(sw.chunk_scenarios(other, 2)[0].theta_start, s1.theta_start)


def test_blocking_angle_and_target_mappings(tmp_path):
    text = """
[sweep]
samples = 3
[scenario]
fault = [[1, 0, 0], [0, 0, 1]]
blocking_angle = [0.0, 0.7, 1.5]
target_x = [1.2, 3.0]
target_y = 1.3
"""
    spec = sw.load_sweep(write(tmp_path, text))
    scen, _, cols = sw.chunk_scenarios(spec, 0)
    k = scen.fault > 0
    np.testing.assert_array_equal(scen.theta_start[k], cols["blocking_angle"])  # faulty joint starts at the angle
    np.testing.assert_array_equal(scen.onset, 0.0)  # ... blocked from t = 0
    tips = np.asarray(jaxfdi.forward_kinematics(jaxfdi.Arm(), scen.theta_goal))
    near = cols["target_x"] == 1.2
    assert np.all(cols["target_reachable"][near]) and not np.any(cols["target_reachable"][~near])
    np.testing.assert_allclose(tips[near], np.broadcast_to([1.2, 1.3], tips[near].shape), atol=1e-9)
    assert np.all(np.linalg.norm(tips[~near] - [3.0, 1.3], axis=1) > 0.5)  # (3, 1.3) is out of reach: nearest point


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


# --- kinematic sweeps ------------------------------------------------------------------


def closed_form_area(joint, angle, l=(1.0, 0.8, 0.6)):
    """One joint blocked, the other two in [0, pi/2]: the zone is a curve of monotonic radius
    rotated by a quarter turn, so its area is (pi/4) (r_max^2 - r_min^2)."""
    l1, l2, l3 = l
    if joint == 1:
        return np.pi / 2 * l2 * l3
    if joint == 2:
        P = l1 + l2 * np.exp(1j * angle)
        g = angle - np.angle(P)
        return np.pi / 2 * abs(P) * l3 * (np.cos(g) + np.sin(g))
    w = l2 + l3 * np.exp(1j * angle)
    d = np.angle(w)
    return np.pi / 2 * l1 * abs(w) * (np.cos(d) + np.sin(d))


def test_zone_areas_exact_against_closed_form_and_grid_count():
    arm = jaxfdi.Arm()
    joints = np.repeat([1, 2, 3], 4)
    angles = np.tile([0.0, 0.4, 1.1, np.pi / 2], 3)
    mask = np.eye(3, dtype=bool)[joints - 1]
    th = np.where(mask, angles[:, None], 0.0)
    # one zone_arcs batch (one compile): the 12 locks, zone 0 and two joints blocked
    mask = np.concatenate([mask, [[False] * 3, [True, True, False]]])
    th = np.concatenate([th, [[0.0] * 3, [0.3, 0.2, 0.0]]])
    area = jaxfdi.zone_areas(arm, mask, th)
    np.testing.assert_allclose(area[:12], [closed_form_area(j, a) for j, a in zip(joints, angles)], rtol=1e-7)
    assert area[13] == 0.0  # two joints blocked: the zone is an arc
    grid = jaxfdi.grid_area(arm, mask[[12, 5]], th[[12, 5]], n=256)
    np.testing.assert_allclose(grid, area[[12, 5]], rtol=0.01)
    assert area[12] > area[:12].max()  # zone 0 holds every fault zone


def test_shipped_sweeps_parse():
    files = sorted((ROOT / "sweeps").glob("*.toml"))
    assert len(files) >= 4
    for f in files:
        spec = sw.load_sweep(f)
        assert spec.plots, f.name  # every shipped sweep has its plot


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


def test_sensor_faults_stuck_gripper_and_outputs_over_a_params_file(tmp_path):
    text = """
[sweep]
samples = 2
outputs = "gripper, theta2"
params_file = "p.json"
[scenario]
fault = [0, 0, 0]
onset = 0.4
encoder_stuck = [[1, 0, 0], [0, 0, 1]]
encoder_drift = [0, 0.1, 0]
gripper_bias_x = [0.0, 0.003]
gripper_bias_y = -0.002
[params]
wait = [0, 10]
"""
    io.save_params(tmp_path / "p.json", jaxfdi.default_params())
    spec = sw.load_sweep(write(tmp_path, text))
    scen, params, cols = sw.chunk_scenarios(spec, spec.chunks_per_param_cell)  # the second params cell
    assert params.diagnosis.outputs == ("theta2", "gripper") and int(params.diagnosis.wait) == 10
    assert sw.cell_params(spec, 0).diagnosis.outputs == ("theta2", "gripper") and int(sw.cell_params(spec, 0).diagnosis.wait) == 0
    np.testing.assert_array_equal(scen.sensor.stuck, np.array([[1, 0, 0], [0, 0, 1]], bool)[cols["cell"] % 4 // 2])
    np.testing.assert_array_equal(scen.sensor.drift[:, 1], 0.1)
    np.testing.assert_array_equal(scen.sensor.onset, 0.4)  # by default the sensor faults start at the actuator onset
    np.testing.assert_array_equal(scen.sensor.gripper_onset, 0.4)
    np.testing.assert_array_equal(scen.sensor.gripper_bias, np.stack([np.array([0.0, 0.003])[cols["cell"] % 2], np.full(len(cols["cell"]), -0.002)], -1))
    # an explicit sensor onset; inf: the sensors stay healthy
    spec = sw.load_sweep(write(tmp_path, text.replace("onset = 0.4", "onset = 0.4\nsensor_onset = [0.25, inf]"), "b.toml"))
    scen, _, cols = sw.chunk_scenarios(spec, 0)
    np.testing.assert_array_equal(scen.sensor.onset[:, 0], cols["sensor_onset"])
    np.testing.assert_array_equal(scen.onset, 0.4)


def scenario_digest(leaves, cols) -> str:
    """sha256 of a chunk's scenario leaves and input columns, rounded to 1e-9 (so a last-bit
    difference of ``exp`` between machines cannot change it)."""
    import hashlib

    h = hashlib.sha256()
    for x in list(leaves) + [cols[k] for k in sorted(cols)]:
        h.update(np.round(np.asarray(x, np.float64), 9).tobytes())
    h.update(",".join(sorted(cols)).encode())
    return h.hexdigest()[:16]


# the coupled plant, random payloads and a gravity grid, tip targets (exact IK)
RIGID_SMALL = """
[sweep]
seed = 4
samples = 5
steps = 300
chunk_size = 8
plant = "rigid"
[scenario]
fault = [[1, 0, 0], [0, 0.5, 1]]
payload = {low = 0.0, high = 2.0}
gravity = [0.0, 9.81]
target_x = {low = 0.8, high = 1.6}
target_y = 0.9
onset_fraction = {low = 0.2, high = 0.6}
"""

# SMALL_ODD's and RIGID_SMALL's chunks, computed with the sweep code from before the section-5
# factors entered it (the shipped sweeps were checked the same way, every leaf and column equal)
BASELINE_DIGESTS = dict(
    SMALL_ODD=["b06887713b2f5651", "c148e13c226d73b4", "3640ae8fbdc5a34a"],
    RIGID_SMALL=["b6ada8502c4ffed1", "779e41c0d185cde7", "0c26be42711ad5bb"],
)


@pytest.mark.parametrize("name", sorted(BASELINE_DIGESTS))
def test_sweeps_without_the_new_factors_draw_the_scenarios_they_always_drew(tmp_path, name):
    # the new factors take no random number and change no field unless a sweep uses them
    spec = sw.load_sweep(write(tmp_path, globals()[name]))
    digests = []
    for c in range(spec.n_chunks):
        scen, _, cols = sw.chunk_scenarios(spec, c)
        digests.append(scenario_digest(jax.tree_util.tree_leaves(scen), cols))
    assert digests == BASELINE_DIGESTS[name]
