"""``jaxfdi.sweep.spec``: configs are checked and name the key, expand into cells and chunks, and
the shipped sweeps parse."""

from pathlib import Path

import numpy as np
import pytest

import jaxfdi
from jaxfdi import sweep as sw
from jaxfdi.cli import main
from sweep.cases import SMALL_ODD, write


def test_rigid_only_sweep_factors_need_the_rigid_plant():
    with pytest.raises(ValueError, match=r"scenario\.payload needs the coupled arm: set sweep\.plant = 'rigid'"):
        jaxfdi.sweep.load_sweep(dict(sweep=dict(name="x"), scenario=dict(payload=1.0)))
    with pytest.raises(ValueError, match=r"sweep\.plant must be one of 'servo', 'rigid'"):
        jaxfdi.sweep.load_sweep(dict(sweep=dict(name="x", plant="lagrange")))


ROOT = Path(__file__).resolve().parents[2]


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
    ("[supervisor]\nrigid_min_duration = 0\n", "supervisor.rigid_min_duration = 0 is outside its allowed range (0, inf) s"),
    ("[supervisor]\nprobe = -0.01\n", "supervisor.probe = -0.01 is outside its allowed range"),
    ('[supervisor]\nambiguous = "wait"\n', "supervisor.ambiguous must be one of 'lock', 'stop'"),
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


def test_shipped_sweeps_parse():
    files = sorted((ROOT / "sweeps").glob("*.toml"))
    assert len(files) >= 4
    for f in files:
        spec = sw.load_sweep(f)
        assert spec.plots, f.name  # every shipped sweep has its plot
