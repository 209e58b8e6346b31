"""Bad input, damaged files and concurrent runs at every entry point: each is refused with a
message that names the field or file (the CLI: one ``error:`` line, exit 2, no traceback),
degenerate but valid inputs get exact answers, and nothing on disk is lost.

The case tables below are counted in the closing note of the reliability issue.
"""

import dataclasses
import json
import os
import re
import shutil
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import jaxfdi
from jaxfdi import io, tuning
from jaxfdi import sweep as sw
from jaxfdi.cli import main

ARM = jaxfdi.Arm()
FREE = jaxfdi.Lock.from_joints({})
BAD_NUMBERS = [np.nan, np.inf, -np.inf, 1 + 2j, "1.0", None, [1.0, "x"]]


def refused(fn, *patterns):
    with pytest.raises(ValueError) as info:
        fn()
    for p in patterns:
        assert re.search(p, str(info.value)), (p, str(info.value))
    return str(info.value)


def cli(capsys, *argv) -> tuple[int, str, str]:
    code = main(list(map(str, argv)))
    out, err = capsys.readouterr()
    return code, out, err


def cli_refused(capsys, *argv, pattern: str):
    code, _, err = cli(capsys, *argv)
    assert code == 2 and err.startswith("error: ") and "Traceback" not in err, err
    assert re.search(pattern, err), (pattern, err)


# ----------------------------------------------------------------------------- Python API

API_CASES = [
    # (what, call, pattern the message must contain)
    ("complex target", lambda: jaxfdi.is_reachable(ARM, FREE, np.array([1 + 1j, 1.0])), r"target must be real"),
    ("string target", lambda: jaxfdi.nearest_reachable(ARM, FREE, ["a", "b"]), r"target must be numeric"),
    ("2 angles for 3 links", lambda: jaxfdi.forward_kinematics(ARM, np.zeros(2)), r"theta must have shape \(\.\.\., 3\)"),
    ("string angles", lambda: jaxfdi.joint_positions(ARM, ["0", "0", "0"]), r"theta must be numeric"),
    ("negative link", lambda: jaxfdi.Arm(lengths=[1.0, -1.0, 1.0]), r"arm.lengths = -1 .* m"),
    ("lower > upper", lambda: jaxfdi.Arm(lower=[1.0, 0, 0], upper=[0.5, 1, 1]), r"lower"),
    ("complex limits", lambda: jaxfdi.Arm(lower=[0, 0, 0j], upper=[1, 1, 1]), r"arm.lower must be real"),
    ("NaN seed", lambda: jaxfdi.make_scenarios([0.1] * 3, [0.5] * 3, seed=np.nan), r"seed must be an integer in \[0, 2\*\*32\)"),
    ("fractional seed", lambda: jaxfdi.make_scenarios([0.1] * 3, [0.5] * 3, seed=1.5), r"seed must be an integer"),
    ("negative seed", lambda: jaxfdi.sample_scenarios(4, seed=-1), r"seed must be an integer"),
    ("seed 2**32", lambda: jaxfdi.sample_scenarios(4, seed=2**32), r"seed must be an integer"),
    ("bool seed", lambda: jaxfdi.sample_scenarios(4, seed=True), r"seed must be an integer"),
    ("complex fault", lambda: jaxfdi.make_scenarios([0.1] * 3, [0.5] * 3, fault=[0, 1j, 0]), r"fault must be real"),
    ("string onset", lambda: jaxfdi.make_scenarios([0.1] * 3, [0.5] * 3, onset="soon"), r"onset must be numeric"),
    ("per-joint lengths disagree", lambda: jaxfdi.default_params(kp=[1.0, 2.0]), r"kp has 2 entries .* give 3"),
    ("NaN gain", lambda: jaxfdi.default_params(k_r=np.nan), r"k_r must be finite"),
    ("zero threshold", lambda: jaxfdi.default_params(threshold=0.0), r"params.detector.threshold = 0 .* V"),
    ("effort gain 1", lambda: jaxfdi.default_params(effort_gain=1.0), r"effort_gain = 1 .*\[0, 1\)"),
    ("hold 0", lambda: jaxfdi.default_params(hold=0), r"hold"),
    ("negative tau", lambda: jaxfdi.default_params(tau=-0.05), r"tau = -0.05 .* s"),
    ("unknown parameter", lambda: jaxfdi.sim.params.with_values(jaxfdi.default_params(), k_x=1.0), r"unknown parameter 'k_x'"),
    ("n_steps 1e12", lambda: jaxfdi.simulate(jaxfdi.sample_scenarios(2), n_steps=10**12), r"n_steps .* int32"),
    ("record of 1e9 steps", lambda: jaxfdi.simulate(jaxfdi.sample_scenarios(2), n_steps=10**9, record=True), r"needs about .* GiB.*record fewer"),
    ("tune seed 1.5", lambda: tuning.TuneConfig(seed=1.5), r"seed must be an integer"),
    ("tune n_steps 1e12", lambda: tuning.TuneConfig(n_steps=10**12), r"n_steps .* int32"),
    ("stream of a NaN seed", lambda: jaxfdi.seeds.stream(np.nan, "tune_faulty"), r"seed must be an integer"),
]


@pytest.mark.parametrize("what,call,pattern", API_CASES, ids=[c[0] for c in API_CASES])
def test_api_refuses_bad_input_naming_the_field(what, call, pattern):
    refused(call, pattern)


@settings(max_examples=30, deadline=None)
@given(field=st.sampled_from(["kp", "ki", "u_max", "k_r", "k_i", "threshold", "effort_gain", "tau", "gain"]), bad=st.sampled_from(BAD_NUMBERS))
def test_default_params_refuses_any_bad_number_in_any_field(field, bad):
    if bad is None and field in ("threshold", "effort_gain"):  # None: the residual generator's default
        assert np.array_equal(getattr(jaxfdi.default_params(**{field: None}).detector, field), getattr(jaxfdi.default_params().detector, field))
        return
    msg = refused(lambda: jaxfdi.default_params(**{field: bad}))
    assert field in msg, msg


@settings(max_examples=30, deadline=None)
@given(field=st.sampled_from(["k_r", "threshold", "smoothing", "effort_pole", "drive_level", "hold"]), bad=st.sampled_from([np.nan, -1.0, 0.0, 1.5, 1e400]))
def test_simulate_refuses_params_that_default_params_refuses(field, bad):
    """The same values are refused whatever the entry: built by hand, they fail in simulate."""
    p = jaxfdi.default_params()
    group = jaxfdi.sim.params.PARAM_GROUPS[field]
    old = getattr(getattr(p, group), field)
    value = np.int32(0) if field == "hold" else np.broadcast_to(np.float64(bad), np.shape(old)).copy()
    bad_p = dataclasses.replace(p, **{group: dataclasses.replace(getattr(p, group), **{field: value})})
    try:
        jaxfdi.sim.params.check_params(bad_p)
    except ValueError:
        pass
    else:  # a value inside the range (e.g. smoothing 0): nothing to refuse
        return
    refused(lambda: jaxfdi.simulate(jaxfdi.sample_scenarios(2), params=bad_p, n_steps=10), field)


# ----------------------------------------------------------------------------- exact degenerate inputs


def test_a_fixed_joint_is_a_locked_joint_everywhere():
    lo, hi = np.array([0.0, 0.5, 0.0]), np.array([np.pi / 2, 0.5, np.pi / 2])
    fixed = jaxfdi.Arm(lower=lo, upper=hi)
    locked = jaxfdi.Lock.from_joints({2: 0.5})
    rng = np.random.default_rng(0)
    theta = lo + (hi - lo) * rng.random((64, 3))
    tips = np.asarray(jaxfdi.forward_kinematics(fixed, theta))
    assert np.all(jaxfdi.is_reachable(fixed, FREE, tips))
    r_fixed = jaxfdi.nearest_reachable(fixed, FREE, tips + 0.3)
    r_lock = jaxfdi.nearest_reachable(jaxfdi.Arm(), locked, tips + 0.3)
    np.testing.assert_allclose(r_fixed.distance, r_lock.distance, atol=1e-5)
    np.testing.assert_allclose(np.asarray(r_fixed.theta)[:, 1], 0.5)
    a_fixed, a_lock = jaxfdi.zone_arcs(fixed, FREE), jaxfdi.zone_arcs(jaxfdi.Arm(), locked)
    assert int(np.sum(a_fixed.valid)) == int(np.sum(a_lock.valid))


def test_far_targets_get_finite_exact_distances_in_float32():
    for target in ([1e30, 1e30], [-3e25, 1e10], [1e20, 0.0]):
        r = jaxfdi.nearest_reachable(ARM, FREE, jnp.asarray(target, jnp.float32))
        expected = np.hypot(*target) - float(np.linalg.norm(np.asarray(r.point, np.float64)))
        assert np.isfinite(float(r.distance)) and abs(float(r.distance) - expected) <= 1e-6 * np.hypot(*target)
    near = jaxfdi.nearest_reachable(ARM, FREE, jnp.asarray([3.0, 0.0], jnp.float32))
    assert abs(float(near.distance) - 0.6) < 1e-6  # within FAR nothing changes


def test_float32_angles_at_their_limit_are_inside():
    top = np.float32(np.pi / 2)  # rounds above the float64 limit
    jaxfdi.is_reachable(ARM, jaxfdi.Lock(np.array([False, True, False]), np.array([0, top, 0], np.float32)), [1.0, 1.0])
    jaxfdi.make_scenarios(np.array([0.1, top, 0.3], np.float32), [0.5] * 3, fault=[0, 1, 0], onset=0.0)
    beyond = jaxfdi.Lock(np.array([False, True, False]), np.array([0, np.pi / 2 + 1e-6, 0]))
    refused(lambda: jaxfdi.is_reachable(ARM, beyond, [1.0, 1.0]), "outside its limits")
    sc = jaxfdi.make_scenarios([0.1, np.pi / 2 + 1e-6, 0.3], [0.5] * 3)
    refused(lambda: jaxfdi.simulate(sc, n_steps=10), "theta_start: joint 2 .* outside its limits")


# ----------------------------------------------------------------------------- params files

PARAMS = jaxfdi.default_params()


def params_file(tmp_path, edit) -> Path:
    data = json.loads(json.dumps(io.jsonable(dict(format=io.PARAMS_FORMAT, params=io.params_to_dict(PARAMS)))))
    edit(data)
    path = tmp_path / "p.json"
    path.write_text(json.dumps(data))
    return path


def set_in(keys, value):
    def edit(data):
        d = data
        for k in keys[:-1]:
            d = d[k]
        d[keys[-1]] = value

    return edit


PARAMS_FILE_CASES = [
    ("NaN threshold (null)", set_in(["params", "detector", "threshold"], [None, 0.1, 0.1]), r"detector.threshold"),
    ("hold 0", set_in(["params", "detector", "hold"], 0), r"hold must be an integer >= 1"),
    ("hold 2.5", set_in(["params", "detector", "hold"], 2.5), r"hold must be an integer"),
    ("negative k_i", set_in(["params", "observer", "k_i"], [-1.0, 1.0, 1.0]), r"params.observer.k_i = -1"),
    ("string k_r", set_in(["params", "observer", "k_r"], "fast"), r"observer.k_r must be numeric"),
    ("two gains for three joints", set_in(["params", "controller", "kp"], [1.0, 2.0]), r"kp must have shape \(3,\)"),
    ("effort gain 1", set_in(["params", "detector", "effort_gain"], [1.0, 0.1, 0.1]), r"effort_gain = 1"),
    ("no params table", lambda d: d.pop("params"), r"no 'params' table"),
    ("params not a table", set_in(["params"], [1, 2]), r"no 'params' table"),
    ("unknown format", set_in(["format"], "other-1"), r"not a jaxfdi params file"),
    ("missing field", lambda d: d["params"]["detector"].pop("hold"), r"'detector' needs fields"),
]


@pytest.mark.parametrize("what,edit,pattern", PARAMS_FILE_CASES, ids=[c[0] for c in PARAMS_FILE_CASES])
def test_params_files_are_checked_like_default_params(tmp_path, what, edit, pattern, capsys):
    path = params_file(tmp_path, edit)
    msg = refused(lambda: io.load_params(path), pattern)
    assert str(path) in msg
    cli_refused(capsys, "demo", "--params", path, "--scenarios", 4, "--steps", 50, "--out", tmp_path / "d", pattern=re.escape(str(path)))


def test_unreadable_params_files_name_the_file(tmp_path, capsys):
    (tmp_path / "bin.json").write_bytes(bytes(range(256)))
    (tmp_path / "folder.json").mkdir()
    (tmp_path / "bad.json").write_text("{not json")
    for name, pattern in (("bin.json", "cannot be read"), ("folder.json", "cannot be read"), ("bad.json", "not valid JSON"), ("none.json", "does not exist")):
        refused(lambda name=name: io.load_params(tmp_path / name), re.escape(name), pattern)
        cli_refused(capsys, "demo", "--params", tmp_path / name, "--out", tmp_path / "d", pattern=pattern)


# ----------------------------------------------------------------------------- sweep files

SMALL = """
[sweep]
name = "small"
samples = 4
steps = 150
chunk_size = 4
[scenario]
fault = [[0, 1, 0], [1, 0, 1]]
"""

SWEEP_CASES = [
    ("seed 1.5", "[sweep]\nseed = 1.5\n", r"sweep.seed must be an integer"),
    ("seed 2**32", "[sweep]\nseed = 4294967296\n", r"sweep.seed must be an integer"),
    ("steps 1e12", "[sweep]\nsteps = 1000000000000\n", r"sweep.steps = 1000000000000 .* int32"),
    ("chunk of 1e9", "[sweep]\nchunk_size = 1000000000\n", r"sweep.chunk_size .* GiB"),
    ("grid of 1e12", "[sweep]\nsamples = 1000000\n[scenario]\nonset = {start = 0, stop = 1, num = 1000000}\n", r"scenarios"),
    ("NaN gain", "[params]\nk_r = nan\n", r"params.k_r = nan"),
    ("string dt", '[sweep]\ndt = "fast"\n', r"sweep.dt"),
    ("missing params file", '[sweep]\nparams_file = "none.json"\n', r"params file .*none.json does not exist"),
]


@pytest.mark.parametrize("what,text,pattern", SWEEP_CASES, ids=[c[0] for c in SWEEP_CASES])
def test_sweep_files_are_refused_before_anything_runs(tmp_path, capsys, what, text, pattern):
    path = tmp_path / "s.toml"
    path.write_text(text)
    refused(lambda: sw.load_sweep(path), pattern)
    cli_refused(capsys, "sweep", path, "--out", tmp_path / "out", "--no-progress", pattern=pattern)
    assert not (tmp_path / "out").exists()  # nothing was started


def write_small(folder) -> Path:
    cfg = Path(folder) / "small.toml"
    cfg.write_text(SMALL)
    return cfg


@pytest.fixture()
def finished(tmp_path):
    """A finished two-chunk sweep and a copy of its results."""
    cfg = write_small(tmp_path)
    spec = sw.load_sweep(cfg)
    out = tmp_path / "out"
    sw.run_sweep(spec, out)
    sw.merge(spec, out)
    return spec, cfg, out, io.load_npz(out / "results.npz", "results")


def damage_replace_by_other_chunk(out):
    shutil.copy(out / "chunks" / "chunk_0000000.npz", out / "chunks" / "chunk_0000001.npz")
    shutil.copy(out / "chunks" / "chunk_0000000.sha256", out / "chunks" / "chunk_0000001.sha256")


def damage_truncate(out):
    path = out / "chunks" / "chunk_0000001.npz"
    path.write_bytes(path.read_bytes()[:100])


def damage_garbage(out):
    (out / "chunks" / "chunk_0000001.npz").write_bytes(b"garbage, not a zip")


def damage_no_checksum(out):
    (out / "chunks" / "chunk_0000001.sha256").unlink()


def damage_foreign_sweep(out):
    other = out.parent / "other"
    cfg = out.parent / "other.toml"
    cfg.write_text(SMALL.replace("steps = 150", "steps = 160"))
    sw.run_sweep(sw.load_sweep(cfg), other)
    for suffix in ("npz", "sha256"):
        shutil.copy(other / "chunks" / f"chunk_0000001.{suffix}", out / "chunks" / f"chunk_0000001.{suffix}")


DAMAGES = {
    "replaced by another chunk": (damage_replace_by_other_chunk, r"holds chunk 0, not 1"),
    "truncated": (damage_truncate, r"checksum mismatch"),
    "garbage": (damage_garbage, r"checksum mismatch"),
    "checksum missing": (damage_no_checksum, r"missing|unfinished"),
    "from another sweep": (damage_foreign_sweep, r"another sweep"),
}


@pytest.mark.parametrize("damage", DAMAGES, ids=list(DAMAGES))
def test_damaged_chunks_are_named_at_merge_and_recomputed_on_resume(finished, capsys, damage):
    spec, cfg, out, before = finished
    fn, pattern = DAMAGES[damage]
    fn(out)
    msg = refused(lambda: sw.load_results(spec, out), r"chunk 1|chunks are missing")
    assert "allow_pickle" not in msg
    cli_refused(capsys, "sweep", cfg, "--out", out, "--merge-only", "--no-plots", pattern=r"chunk")
    code, text, err = cli(capsys, "sweep", cfg, "--out", out, "--resume", "--no-plots", "--no-progress")
    assert code == 0, err
    if damage != "checksum missing":  # a chunk without its checksum is simply unfinished
        assert re.search(rf"recomputed chunk 1 \(the file on disk: .*{pattern}", text), text
    after = io.load_npz(out / "results.npz", "results")
    assert set(after) == set(before)
    for k in before:  # the same program on the same shapes: bitwise
        np.testing.assert_array_equal(after[k], before[k], err_msg=k)


def test_a_second_run_into_a_locked_folder_is_refused_and_a_stale_lock_taken_over(finished, capsys):
    spec, cfg, out, before = finished
    lock = sw.store.lock_path(out, 0)
    lock.write_text(f"{os.getpid()} {__import__('socket').gethostname()}\n")  # a live run (this test)
    refused(lambda: sw.run_sweep(spec, out, resume=True), r"another run \(process \d+ on .*\) is writing into")
    cli_refused(capsys, "sweep", cfg, "--out", out, "--resume", "--no-progress", pattern=r"another run")
    assert lock.exists()  # the live run's lock is left alone
    dead = 2**22 + 12345  # above the default pid_max: no such process
    lock.write_text(f"{dead} {__import__('socket').gethostname()}\n")
    t = sw.run_sweep(spec, out, resume=True)
    assert t["chunks_run"] == 0 and t["chunks_skipped"] == spec.n_chunks and not lock.exists()


def test_another_sweep_into_the_same_folder_is_refused_and_nothing_is_lost(finished, tmp_path, capsys):
    spec, cfg, out, before = finished
    other = tmp_path / "other.toml"
    other.write_text(SMALL.replace("samples = 4", "samples = 8"))
    stamp = {p.name: p.stat().st_mtime_ns for p in (out / "chunks").iterdir()}
    cli_refused(capsys, "sweep", other, "--out", out, "--no-progress", pattern=r"holds a different sweep")
    cli_refused(capsys, "sweep", other, "--out", out, "--resume", "--no-progress", pattern=r"holds a different sweep")
    assert {p.name: p.stat().st_mtime_ns for p in (out / "chunks").iterdir()} == stamp


def test_results_follow_the_umask(finished):
    _, _, out, _ = finished
    mask = os.umask(0)
    os.umask(mask)
    for p in [out / "manifest.json", out / "results.npz", *(out / "chunks").iterdir()]:
        assert p.stat().st_mode & 0o777 == 0o666 & ~mask, p


# ----------------------------------------------------------------------------- output folders


def test_unwritable_or_wrong_outputs_are_refused_before_the_work(tmp_path, capsys):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    cli_refused(capsys, "demo", "--scenarios", 4, "--steps", 50, "--out", a_file, pattern=r"is a file, not a folder")
    cli_refused(capsys, "demo", "--scenarios", 4, "--steps", 50, "--out", a_file / "sub", pattern=r"not writable")  # even for root
    cli_refused(capsys, "tune", "--iterations", 1, "--out", a_file / "t.json", pattern=r"a_file is a file, not a folder")
    cli_refused(capsys, "sweep", write_small(tmp_path), "--out", a_file, "--no-progress", pattern=r"is a file, not a folder")
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        if os.access(locked, os.W_OK):  # root ignores permissions: nothing to test here
            pytest.skip("running as root: a read-only folder is writable")
        cli_refused(capsys, "demo", "--scenarios", 4, "--steps", 50, "--out", locked / "d", pattern=r"not writable")
    finally:
        locked.chmod(0o700)


def read_only_commands(tmp_path, ro) -> list:
    """``(argv, pattern)`` of each long command writing into the read-only folder ``ro``."""
    small = write_small(tmp_path)
    quick = ["--iterations", "1", "--batch-size", "8", "--steps", "50", "--calibration-runs", "0", "--eval-scenarios", "0", "--no-progress"]
    return [
        (["sweep", small, "--out", ro / "s", "--no-progress"], r"the sweep output folder .*ro/s is not writable: Read-only file system"),
        (["sweep", small, "--out", ro, "--resume", "--no-progress"], r"the sweep output folder .*ro is not writable"),
        (["tune", *quick, "--out", ro / "t.json"], r"the folder of --out .*ro is not writable"),
        (["tune", *quick, "--out", tmp_path / "t.json", "--checkpoint", ro / "c.npz"], r"the folder of --checkpoint .*ro is not writable"),
        (["compare", "--generators", "observer", "--out", ro / "c", "--no-progress"], r"the --out folder .*ro/c is not writable"),
    ]


def test_a_read_only_output_folder_is_refused_before_any_work(tmp_path, capsys, monkeypatch):
    """A read-only file system (EROFS, which stops root too) through the writability probe; and,
    when not running as root, a folder without write permission for real."""
    from jaxfdi.cli import compare, sweep, tune

    for module, name in ((sweep.sw, "run_sweep"), (tune.tuning, "tune"), (compare, "compare_each")):
        monkeypatch.setattr(module, name, lambda *a, **k: pytest.fail("work started in a read-only folder"))
    ro = tmp_path / "ro"
    ro.mkdir()
    real = io.probe_writable

    def probe(path):
        if Path(path).resolve().is_relative_to(ro.resolve()):
            raise OSError(30, "Read-only file system", str(path))  # EROFS
        real(path)

    monkeypatch.setattr(io, "probe_writable", probe)
    for argv, pattern in read_only_commands(tmp_path, ro):
        cli_refused(capsys, *argv, pattern=pattern)
    assert sorted(p.name for p in ro.rglob("*")) == ["c", "s"]  # the folders asked for, nothing in them
    monkeypatch.setattr(io, "probe_writable", real)
    if os.geteuid() != 0:  # root writes into a folder without write permission: the probe above covers it
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o500)
        try:
            for argv, _ in read_only_commands(tmp_path, locked):
                cli_refused(capsys, *argv, pattern=r"is not writable: Permission denied")
        finally:
            locked.chmod(0o700)


def test_zones_writes_into_a_new_folder_and_refuses_a_folder_as_file(tmp_path, capsys):
    code, text, err = cli(capsys, "zones", "--lock", "2=0.5", "--grid", 40, "--out", tmp_path / "new" / "sub" / "z.png")
    assert code == 0 and (tmp_path / "new" / "sub" / "z.png").exists(), err
    (tmp_path / "dir.png").mkdir()
    cli_refused(capsys, "zones", "--lock", "2=0.5", "--out", tmp_path / "dir.png", pattern=r"is a folder")


def test_cli_bad_numbers_and_file_system_errors_are_one_error_line(tmp_path, capsys):
    cli_refused(capsys, "reach", "--target", "nan", "1", pattern=r"target")
    cli_refused(capsys, "reach", "--target", "1", "1", "--limits", "0", "nan", "0", "1", "0", "1", pattern=r"finite|lower|upper")
    cli_refused(capsys, "tune", "--seed", "-1", "--out", tmp_path / "t.json", pattern=r"--seed must be an integer")
    cli_refused(capsys, "tune", "--steps", 10**12, "--out", tmp_path / "t.json", pattern=r"--steps = 1000000000000 .* int32")
    cfg = tmp_path / "tune.json"
    cfg.write_text('{"seed": 1.5}')
    cli_refused(capsys, "tune", "--config", cfg, "--out", tmp_path / "t.json", pattern=r"'seed' must be an integer")
    lo, hi = np.array([0.0, 0.5, 0.0]), np.array([np.pi / 2, 0.5, np.pi / 2])
    x, y = np.asarray(jaxfdi.forward_kinematics(jaxfdi.Arm(lower=lo, upper=hi), np.array([0.3, 0.5, 0.4])))
    limits = [f"{v:.17g}" for pair in zip(lo, hi) for v in pair]
    code, text, err = cli(capsys, "reach", "--target", f"{x:.17g}", f"{y:.17g}", "--limits", *limits, "--json")
    assert code == 0 and json.loads(text)["reachable"] is True, (text, err)  # the fixed joint is locked, not a wall


def test_the_supervisor_treats_a_fixed_joint_as_locked():
    lo, hi = np.array([0.0, 0.5, 0.0]), np.array([np.pi / 2, 0.5, np.pi / 2])
    arm = jaxfdi.Arm(lower=lo, upper=hi)
    sc = jaxfdi.make_scenarios([0.2, 0.5, 0.2], [[1.2, 0.5, 0.9], [0.9, 0.5, 1.4]], move_duration=1.0, fault=[1, 0, 0], onset=0.3, seed=[1, 2])
    m = jaxfdi.simulate(sc, arm=arm, n_steps=2500, supervisor=True, dtype=jnp.float64)
    assert np.all(np.asarray(m.isolation_correct))
    np.testing.assert_allclose(np.asarray(m.final_theta)[:, 1], 0.5, atol=1e-9)  # never moved
    assert np.all(np.asarray(m.excess_error) < 2e-3), m.excess_error


def test_the_manifest_is_created_exclusively(tmp_path):
    path = tmp_path / "m.json"
    io.save_json(path, dict(a=1), exclusive=True)
    with pytest.raises(FileExistsError):
        io.save_json(path, dict(a=2), exclusive=True)  # a second run that lost the race
    assert json.loads(path.read_text()) == dict(a=1) and sorted(p.name for p in tmp_path.iterdir()) == ["m.json"]


def test_an_internal_error_shows_its_traceback_and_says_it_is_a_bug(monkeypatch, capsys):
    from jaxfdi.cli import kinematics

    def broken(*args, **kwargs):
        raise RuntimeError("planted bug")

    monkeypatch.setattr(kinematics, "nearest_reachable", broken)
    code, _, err = cli(capsys, "reach", "--target", "1", "1")
    assert code == 1 and "Traceback" in err and "planted bug" in err and "a bug, not your input" in err, err
